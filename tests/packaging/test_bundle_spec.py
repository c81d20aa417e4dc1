"""The PyInstaller spec, its runtime hook and numba cache locator, and app/resources.py: fast checks.

The full bundle build takes about half a minute and its smoke test (packaging/smoke-bundle.sh:
the built executable's --version, plan, doctor, a shot on the virtual rig) lives in
packaging/build-bundle.sh (`make bundle`), not here. These tests check, without building:
- what the spec hands PyInstaller. The spec is executed with recorders standing in for
  PyInstaller's build classes (Analysis, PYZ, EXE, COLLECT: PyInstaller injects them when it
  runs a spec); the recorded arguments are compared with independent facts: system/paths.toml's
  executable name, the files under app/ and assets/, the python-gphoto2 wheel's driver folders,
  and where app/resources.py and the runtime hook will look in the frozen bundle;
- that app/ never imports what the spec excludes (read from app/'s source with ast);
- the runtime hook's environment, run as PyInstaller runs it (a fresh module with _MEIPASS set);
- the numba cache locator with real numba compiles of a function whose ``co_filename`` is
  relative, as in a bundle, with ``sys.frozen`` set.
"""

from __future__ import annotations

import ast
import functools
import os
import runpy
import sys
import tomllib
import types
from pathlib import Path, PurePosixPath

import pytest

REPO = Path(__file__).resolve().parents[2]
SPEC = REPO / "packaging" / "bokeh-booth.spec"
RUNTIME = REPO / "packaging" / "runtime"
PATHS = tomllib.loads((REPO / "system" / "paths.toml").read_text())


class Recorder:
    """Stands in for one PyInstaller build class (Analysis, PYZ, EXE, COLLECT): keeps its arguments."""

    def __init__(self, kind: str, calls: dict):
        self.kind, self.calls = kind, calls

    def __call__(self, *args, **kwargs):
        self.calls[self.kind] = (args, kwargs)
        # Analysis's result is used for its attributes (a.pure, a.binaries, ...): any value will do.
        return type(self.kind, (), {"pure": [], "scripts": [], "binaries": [], "datas": []})()


@functools.lru_cache(maxsize=1)
def execute_spec() -> dict:
    """The spec's calls of PyInstaller's build classes: kind → (args, kwargs)."""
    calls: dict = {}
    namespace = {name: Recorder(name, calls) for name in ("Analysis", "PYZ", "EXE", "COLLECT")}
    namespace["SPECPATH"] = str(SPEC.parent)  # PyInstaller sets it to the spec's folder
    exec(compile(SPEC.read_text(), str(SPEC), "exec"), namespace)
    return calls


@pytest.fixture
def spec() -> dict:
    return execute_spec()


def analysis(spec) -> dict:
    return spec["Analysis"][1]


def test_executable_and_dist_folder_are_named_as_paths_toml_says(spec):
    name = PurePosixPath(PATHS["executable"]).name
    assert PurePosixPath(PATHS["executable"]).parent == PurePosixPath(PATHS["install_dir"])
    assert spec["EXE"][1]["name"] == name
    assert spec["EXE"][1]["exclude_binaries"] is True  # one-folder, not one-file
    assert spec["COLLECT"][1]["name"] == name


def test_entry_point_is_the_cli_main(spec):
    ((script,),) = spec["Analysis"][0]
    tree = ast.parse(Path(script).read_text())
    imports = [(node.module, alias.name) for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)
               for alias in node.names]
    assert ("app.cli", "main") in imports


def test_every_app_module_is_analysed(spec):
    on_disk = {".".join(p.relative_to(REPO).with_suffix("").parts).removesuffix(".__init__")
               for p in (REPO / "app").rglob("*.py") if "__pycache__" not in p.parts}
    assert on_disk <= set(analysis(spec)["hiddenimports"])
    assert {"app.cli", "app.compose.kernels", "app.render.gl"} <= on_disk


def test_qt_gl_and_locator_modules_are_analysed(spec):
    hidden = set(analysis(spec)["hiddenimports"])
    assert {"PySide6.QtWidgets", "PySide6.QtOpenGLWidgets", "glcontext.egl", "bokeh_booth_numba_cache"} <= hidden
    # The locator must be findable on the analysis path.
    assert any((Path(p) / "bokeh_booth_numba_cache.py").is_file() for p in analysis(spec)["pathex"])


def test_assets_land_where_the_frozen_resolver_looks(spec, monkeypatch, tmp_path):
    from app import resources

    monkeypatch.setattr(sys, "frozen", True, raising=False)
    monkeypatch.setattr(sys, "_MEIPASS", str(tmp_path), raising=False)
    assets_in_bundle = resources.assets_dir().relative_to(tmp_path)
    datas = {(Path(src).resolve(), PurePosixPath(dest)) for src, dest in analysis(spec)["datas"]}
    source_assets = REPO / "assets"
    wanted = [p for p in source_assets.rglob("*") if p.is_file() and "__pycache__" not in p.parts]
    assert any(p.suffix == ".glb" for p in wanted) and (source_assets / "presets/looks.json") in wanted
    for path in wanted:
        dest = PurePosixPath(*assets_in_bundle.parts) / path.parent.relative_to(source_assets).as_posix()
        assert (path.resolve(), PurePosixPath(str(dest).rstrip("/."))) in datas, path


def test_every_language_is_bundled_compiled(spec):
    """Each .ts has its .qm (made by make setup) among the bundle's data, where app.ui.i18n looks."""
    datas = {(Path(src).resolve(), PurePosixPath(dest)) for src, dest in analysis(spec)["datas"]}
    sources = sorted((REPO / "assets" / "translations").glob("*.ts"))
    assert {p.stem for p in sources} >= {"bokeh_booth_de", "bokeh_booth_en"}
    for ts in sources:
        assert (ts.with_suffix(".qm").resolve(), PurePosixPath("assets/translations")) in datas, ts.name


def test_libgphoto2_drivers_are_where_the_runtime_hook_points(spec, monkeypatch, tmp_path):
    import gphoto2

    wheel_drivers = Path(gphoto2.__file__).resolve().parent / "libgphoto2"
    binaries = {(Path(src).name, dest) for src, dest in analysis(spec)["binaries"]}
    env = run_runtime_hook(monkeypatch, tmp_path)
    for folder, variable in (("camlibs", "CAMLIBS"), ("iolibs", "IOLIBS")):
        dest = Path(env[variable]).relative_to(tmp_path).as_posix()
        on_wheel = sorted(p.name for p in (wheel_drivers / folder).glob("*.so"))
        assert on_wheel, f"the gphoto2 wheel has no {folder}"
        assert {(name, dest) for name in on_wheel} <= binaries, folder
    assert any(name == "ptp2.so" for name, _ in binaries)  # the driver PTP cameras use


def test_excluded_packages_are_not_imported_by_the_app(spec):
    excluded = set(analysis(spec)["excludes"])
    assert {"pytest", "skimage", "PyInstaller"} <= excluded
    assert "scipy" not in excluded   # calibration fits with scipy.optimize on the appliance
    offenders = []
    for path in (REPO / "app").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module] if isinstance(node, ast.ImportFrom) and node.module and node.level == 0
                     else [])
            offenders += [f"{path.relative_to(REPO)}: {n}" for n in names if n.split(".")[0] in excluded]
    assert offenders == []


def run_runtime_hook(monkeypatch, meipass: Path, **environ) -> dict:
    """Run the runtime hook as the bootloader does (a fresh module, _MEIPASS set); its environment."""
    for name in ("CAMLIBS", "IOLIBS", "NUMBA_CACHE_DIR", "NUMBA_CACHE_LOCATOR_CLASSES", "VCAMERADIR", "XDG_CACHE_HOME"):
        # setenv first so that monkeypatch records the original state (even "unset") and restores
        # it after the test: the hook sets these itself, and they must not leak into later tests.
        monkeypatch.setenv(name, "")
        monkeypatch.delenv(name)
    for name, value in environ.items():
        monkeypatch.setenv(name, value)
    monkeypatch.setattr(sys, "_MEIPASS", str(meipass), raising=False)
    (hook,) = execute_spec()["Analysis"][1]["runtime_hooks"]
    runpy.run_path(hook, run_name="__main__")
    return dict(os.environ)


def test_runtime_hook_environment(monkeypatch, tmp_path):
    env = run_runtime_hook(monkeypatch, tmp_path, XDG_CACHE_HOME=str(tmp_path / "cache"))
    assert env["CAMLIBS"] == str(tmp_path / "gphoto2/libgphoto2/camlibs")
    assert env["IOLIBS"] == str(tmp_path / "gphoto2/libgphoto2/iolibs")
    assert env["NUMBA_CACHE_DIR"] == str(tmp_path / "cache/bokeh-booth/numba")
    module, cls = env["NUMBA_CACHE_LOCATOR_CLASSES"].rsplit(".", 1)
    assert (RUNTIME / f"{module}.py").is_file() and f"class {cls}(" in (RUNTIME / f"{module}.py").read_text()
    # The virtual camera swaps the port drivers for the virtual USB one, as the gphoto2 package does.
    virtual = run_runtime_hook(monkeypatch, tmp_path, VCAMERADIR=str(tmp_path))
    assert virtual["IOLIBS"] == str(tmp_path / "gphoto2/libgphoto2/vusb")
    # An operator's NUMBA_CACHE_DIR is kept.
    kept = run_runtime_hook(monkeypatch, tmp_path, NUMBA_CACHE_DIR=str(tmp_path / "mine"))
    assert kept["NUMBA_CACHE_DIR"] == str(tmp_path / "mine")


# ------------------------------------------------------------------------- numba cache locator

@pytest.fixture
def frozen_numba(monkeypatch, tmp_path):
    """numba configured as in the bundle: sys.frozen set, the bundle's locator, a cache folder."""
    import numba
    from numba.core import config

    monkeypatch.syspath_prepend(str(RUNTIME))
    monkeypatch.setattr(sys, "frozen", True, raising=False)
    monkeypatch.setattr(config, "CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(config, "CACHE_LOCATOR_CLASSES", "bokeh_booth_numba_cache.FrozenBundleCacheLocator")
    return numba


def bundled_function(name: str):
    """A function as PyInstaller freezes it: ``co_filename`` relative, no source file on disk."""
    module = types.ModuleType("frozen_probe")
    exec(compile(f"def {name}(x):\n    return x * 2 + 1\n", "app/compose/frozen_probe.py", "exec"), module.__dict__)
    return getattr(module, name)


def test_locator_caches_frozen_code_and_reuses_it(frozen_numba, tmp_path):
    first = frozen_numba.njit(cache=True)(bundled_function("twice_plus_one"))
    assert first(20) == 41
    assert list((tmp_path / "cache" / "app" / "compose").glob("frozen_probe.twice_plus_one-*.nbi"))
    again = frozen_numba.njit(cache=True)(bundled_function("twice_plus_one"))
    assert again(20) == 41
    assert sum(again.stats.cache_hits.values()) == 1 and not again.stats.cache_misses


def test_locator_falls_back_to_the_temporary_folder(frozen_numba, tmp_path, monkeypatch):
    import tempfile

    from numba.core import config

    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")  # makedirs below a file fails, as on a read-only home
    monkeypatch.setattr(config, "CACHE_DIR", str(blocker / "numba"))
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    function = frozen_numba.njit(cache=True)(bundled_function("fallback_probe"))
    assert function(1) == 3
    assert list((tmp_path / "tmp").glob(f"bokeh-booth-numba-{os.getuid()}/app/compose/*.nbi"))


def test_locator_declines_when_not_frozen(monkeypatch):
    monkeypatch.syspath_prepend(str(RUNTIME))
    import bokeh_booth_numba_cache

    monkeypatch.delattr(sys, "frozen", raising=False)
    assert bokeh_booth_numba_cache.FrozenBundleCacheLocator.from_function(bundled_function("f"), "app/x.py") is None


# ------------------------------------------------------------------------------ app/resources.py

def test_assets_dir_in_the_checkout_and_in_a_bundle(monkeypatch, tmp_path):
    from app import resources

    monkeypatch.delattr(sys, "frozen", raising=False)
    assert resources.bundle_root() is None
    assert (resources.assets_dir() / "presets" / "looks.json").is_file()
    monkeypatch.setattr(sys, "frozen", True, raising=False)
    monkeypatch.setattr(sys, "_MEIPASS", str(tmp_path), raising=False)
    assert resources.assets_dir() == tmp_path / "assets"
