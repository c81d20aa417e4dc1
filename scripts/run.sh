#!/usr/bin/env bash
# `make run`: the product's main job. With a screen (X11 or Wayland) it starts the kiosk on the
# virtual rig in development mode (both windows on one screen); without one, it takes a picture
# headlessly on the virtual rig and says where it is.
set -euo pipefail
PY=${PY:-.venv/bin/python}
if [ -n "${DISPLAY:-}" ] || [ -n "${WAYLAND_DISPLAY:-}" ]; then
  exec "$PY" -m app kiosk --development "$@"
fi
echo "No screen (DISPLAY/WAYLAND_DISPLAY unset): taking a picture on the virtual rig instead of starting the kiosk."
mkdir -p out
# --force: out/ is this script's own, so the previous run's photos may be replaced.
"$PY" -m app shoot --scene room-spheres --preset classic-50 --out out/room-spheres.png --layers-out out/room-spheres-layers \
  --force "$@"
echo "The picture: out/room-spheres.png (its shot record: out/room-spheres.json; every photo: out/room-spheres-layers/)"
