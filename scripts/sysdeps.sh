#!/usr/bin/env bash
# Installs the Debian libraries that pwkit's wheels need at import time, when missing:
#   libusb-1.0-0  open3d (CPU build) loads it at import
#   libegl1, libgl1  MuJoCo headless rendering through EGL (MUJOCO_GL=egl)
#   libosmesa6    MuJoCo software rendering fallback (MUJOCO_GL=osmesa)
#   chromium      the headless browser the UI tests drive (PWKIT_SYSDEPS_MINIMAL=1 skips it)
set -u
pkgs=(libusb-1.0-0 libegl1 libgl1 libosmesa6)
[ "${PWKIT_SYSDEPS_MINIMAL:-0}" = "1" ] || pkgs+=(chromium)
need=()
for pkg in "${pkgs[@]}"; do
  dpkg -s "$pkg" >/dev/null 2>&1 || need+=("$pkg")
done
[ ${#need[@]} -eq 0 ] && exit 0
echo "[setup] system libraries missing: ${need[*]}"
if ! command -v apt-get >/dev/null 2>&1; then
  echo "[setup] no apt-get here: install ${need[*]} with your system's package manager (see environment.md)" >&2
  exit 1
fi
SUDO=""
[ "$(id -u)" -ne 0 ] && SUDO="sudo"
echo "[setup] installing them with apt-get"
$SUDO apt-get update -qq >/dev/null && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${need[@]}" >/dev/null \
  || { echo "[setup] apt-get failed: install ${need[*]} yourself (see environment.md)" >&2; exit 1; }
echo "[setup] installed ${need[*]}"
