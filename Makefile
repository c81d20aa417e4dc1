# Bokeh Booth: everything a fresh machine needs, in two commands (`make run`, `make test`).
# `make setup` is idempotent: it re-runs only when pyproject.toml or this file changed.

PYTHON_SYSTEM ?= python3
VENV          := .venv
PY            := $(VENV)/bin/python
STAMP         := $(VENV)/.setup-stamp

# Debian packages Qt (xcb), Mesa EGL and Xvfb need; see shared/design/HARDWARE-NOTES.md.
DEB_PACKAGES := libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libglib2.0-0 libfontconfig1 libdbus-1-3 \
  libxcb-cursor0 libxcb-icccm4 libxcb-keysyms1 libxcb-image0 libxcb-render-util0 libxcb-xkb1 \
  libxkbcommon-x11-0 libxkbcommon0 libxcb-shape0 libxcb-randr0 libxcb-xinerama0 libxcb-xfixes0 \
  libxrender1 libxi6 libsm6 libx11-6 xvfb xauth systemd nodejs \
  sway grim jq libwayland-egl1
# (sway, grim, jq, libwayland-egl1: tests/appliance/ runs the kiosk under headless sway; without
# libwayland-egl1 PySide6's wayland-egl plugin fails.)
# What the appliance image build needs besides (make image only).
IMAGE_DEB_PACKAGES := debootstrap fdisk dosfstools mtools zstd
# What booting the image in an emulator needs (make image-test only).
IMAGE_TEST_DEB_PACKAGES := qemu-system-x86 ovmf fdisk e2fsprogs

.PHONY: setup run test bench scenes clean bundle image image-test translations

# The compiled translations (generated, not committed): one .qm per assets/translations/*.ts, so a
# language is added by dropping its .ts there (app/ui/i18n.py).
TS_FILES := $(wildcard assets/translations/bokeh_booth_*.ts)
QM_FILES := $(TS_FILES:.ts=.qm)

setup: $(STAMP) $(QM_FILES)

translations: $(QM_FILES)

assets/translations/%.qm: assets/translations/%.ts $(STAMP)
	$(VENV)/bin/pyside6-lrelease -silent $< -qm $@

$(STAMP): pyproject.toml Makefile
	@scripts/install-system-packages.sh $(DEB_PACKAGES)
	@test -x $(PY) || $(PYTHON_SYSTEM) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test,bundle]'
	$(PY) -m scripts.make_scenes --out assets/scenes
	$(PY) -m scripts.make_look_examples
	$(PY) -m scripts.make_scene_pictures
	@touch $(STAMP)

scenes: setup
	$(PY) -m scripts.make_scenes --out assets/scenes
	$(PY) -m scripts.make_scene_pictures

# The product's main job on the virtual rig: the kiosk where there is a screen, else a picture.
run: setup
	PY=$(PY) scripts/run.sh

# Lint (ruff) and types (mypy), configured in pyproject.toml, then the whole suite under a
# virtual X server so Qt's OpenGL widgets get a context.
test: setup
	$(PY) -m ruff check app tests scripts
	$(PY) -m mypy
	QT_QPA_PLATFORM=offscreen xvfb-run -a -s "-screen 0 1920x1080x24" $(PY) -m pytest $(PYTEST_ARGS)

bench: setup
	$(PY) -m tests.bench $(BENCH_ARGS)

# The PyInstaller one-folder bundle dist/bokeh-booth/, then its smoke test (packaging/README.md).
bundle: setup
	packaging/build-bundle.sh

# The appliance image: a Debian root file system, a tarball and a disk image in build/ (root).
image: bundle
	@scripts/install-system-packages.sh $(IMAGE_DEB_PACKAGES)
	packaging/build-image.sh

# Boot the built disk image in QEMU (TCG here, KVM where it works) and check it from outside:
# both heads, a shot by input injection, a reboot, a killed application (packaging/image_test.py).
# Run `make image` first; takes several minutes under TCG. Artefacts in build/image-test/.
image-test: setup
	@scripts/install-system-packages.sh $(IMAGE_TEST_DEB_PACKAGES)
	QT_QPA_PLATFORM=offscreen $(PY) packaging/image_test.py $(IMAGE_TEST_ARGS)

clean:
	rm -rf $(VENV) build dist .pytest_cache .mypy_cache .ruff_cache bench-results
