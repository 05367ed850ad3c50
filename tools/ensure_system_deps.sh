#!/usr/bin/env bash
# Installs the system libraries that the Python wheels link to and pip cannot bring:
# Open3D's libOpen3D needs libusb, libGL, libEGL, libX11 and libgomp (even the CPU build,
# at import); Drake's vendored LCM needs glib. The tests open uvms log report's pages and
# replay.html in a headless browser: Debian's chromium. On a minimal Debian (a python:3.11-slim
# image, say) some are missing. Runs apt-get as root (or with sudo); otherwise stops and
# says exactly what to install.
set -euo pipefail
declare -A package_of=(
  [libusb-1.0.so.0]=libusb-1.0-0
  [libGL.so.1]=libgl1
  [libEGL.so.1]=libegl1
  [libX11.so.6]=libx11-6
  [libgomp.so.1]=libgomp1
  [libglib-2.0.so.0]=libglib2.0-0
)
have=$(ldconfig -p 2>/dev/null || true)
need=()
for so in "${!package_of[@]}"; do
  grep -qE "[[:space:]]${so//./\\.}[[:space:]]" <<<"$have" || need+=("${package_of[$so]}")
done
command -v chromium >/dev/null || need+=(chromium)
[ ${#need[@]} -eq 0 ] && exit 0
if [ "$(id -u)" -eq 0 ]; then sudo=""; elif command -v sudo >/dev/null && sudo -n true 2>/dev/null; then sudo="sudo"; else
  echo "error: missing system packages: ${need[*]}" >&2
  echo "install them with:  sudo apt-get update && sudo apt-get install -y ${need[*]}" >&2
  exit 1
fi
if ! command -v apt-get >/dev/null; then
  echo "error: missing system libraries ${need[*]} and no apt-get here; install them with your package manager" >&2
  exit 1
fi
echo "installing system packages: ${need[*]}"
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq "${need[@]}" >/dev/null
