#!/usr/bin/env bash
# Debian packages that `charanim preview` needs to render headless on the CPU: EGL (glvnd) with
# Mesa's EGL vendor, GBM and the llvmpipe software rasterizer (swrast_dri). moderngl (PyPI) opens a
# standalone OpenGL 3.3 context through EGL with them; no GPU and no display are needed.
# chromium is the headless browser the tests of `charanim edit` drive with Playwright (as its
# executable: Playwright's own browser download is not used).
# libsuitesparse-dev is what scikit-sparse (CHOLMOD, the ARAP solver) builds and links against.
# Idempotent and quiet: installs only what is missing, and does nothing when everything is there.
set -euo pipefail
packages=(libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri libgbm1 chromium libsuitesparse-dev)
missing=()
for pkg in "${packages[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$pkg")
    fi
done
if [ "${#missing[@]}" -eq 0 ]; then
    exit 0
fi
if ! command -v apt-get >/dev/null 2>&1; then
    echo "system-deps: apt-get not found; install ${missing[*]} by hand" >&2
    exit 1
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then
    SUDO="sudo"
fi
echo "system-deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq >/dev/null
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
