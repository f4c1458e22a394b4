#!/usr/bin/env bash
# System libraries visuoteach needs beyond pip: Mesa for MuJoCo's offscreen rendering on the CPU
# (EGL: libegl1 libegl-mesa0 libgl1-mesa-dri; OSMesa: libosmesa6) and libgl1 for OpenCV's GUI-less build.
# Debian/Ubuntu with apt-get; elsewhere it says what to install and exits 0 (doctor reports what works).
set -euo pipefail
PKGS=(libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libosmesa6)
if ! command -v apt-get >/dev/null 2>&1; then
  echo "install-system-deps: no apt-get here; install the equivalents of: ${PKGS[*]}" >&2
  exit 0
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
missing=()
for p in "${PKGS[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  echo "install-system-deps: all present (${PKGS[*]})"
  exit 0
fi
echo "install-system-deps: installing ${missing[*]}"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
