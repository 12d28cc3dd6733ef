#!/usr/bin/env bash
# One-time set-up for `make test` / `make demo` on a fresh Debian machine: Debian GL libraries for headless
# rendering, a .venv with rbpf installed editable (+ dev and tensorboard extras), and the OSMesa fallback when EGL fails.
# Idempotent: prints what it installs and skips what is already there.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
VENV=${VENV:-.venv}
EGL_PKGS=(libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libopengl0)
OSMESA_PKGS=(libosmesa6)

as_root() {
  if [ "$(id -u)" = 0 ]; then "$@"
  elif command -v sudo >/dev/null 2>&1; then sudo "$@"
  else echo "setup: need root to run: $*" >&2; return 1; fi
}

apt_updated=0
apt_install() {  # install the Debian packages among "$@" that are missing
  local missing=()
  for p in "$@"; do dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p"); done
  if [ ${#missing[@]} -eq 0 ]; then echo "setup: Debian packages present: $*"; return 0; fi
  if ! command -v apt-get >/dev/null 2>&1; then
    echo "setup: missing GL libraries ${missing[*]} and no apt-get; install them with your package manager" >&2
    return 1
  fi
  echo "setup: installing Debian packages: ${missing[*]}"
  if [ $apt_updated = 0 ]; then as_root apt-get update -qq; apt_updated=1; fi
  DEBIAN_FRONTEND=noninteractive as_root apt-get install -y -qq --no-install-recommends "${missing[@]}"
}

apt_install "${EGL_PKGS[@]}"

if [ ! -x "$VENV/bin/python" ]; then
  echo "setup: creating $VENV with $($PYTHON --version 2>&1)"
  "$PYTHON" -m venv "$VENV"
fi
echo "setup: installing rbpf (editable, dev + tensorboard extras) into $VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip
"$VENV/bin/python" -m pip install -q -e ".[dev,tensorboard]"  # tensorboard: the logger test runs, not skips

# Which offscreen GL platform works? (EGL first; OSMesa as the fallback.)
probe() {
  PYOPENGL_PLATFORM=$1 "$VENV/bin/python" - >/dev/null 2>&1 <<'PY'
import numpy as np
np.infty = np.inf  # pyrender 0.1.45 still uses it
import pyrender
pyrender.OffscreenRenderer(8, 8).delete()
PY
}
if probe egl; then
  echo "setup: headless rendering through EGL works"
else
  echo "setup: EGL rendering failed; setting up the OSMesa fallback"
  apt_install "${OSMESA_PKGS[@]}"
  # Its own pip step: pinning PyOpenGL in pyrender's resolve drags pyrender back to 0.1.18.
  "$VENV/bin/python" -m pip install -q "PyOpenGL==3.1.10"
  if probe osmesa; then echo "setup: headless rendering through OSMesa works"
  else echo "setup: neither EGL nor OSMesa rendering works; see README (Set-up)" >&2; exit 1; fi
fi
