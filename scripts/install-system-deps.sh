#!/usr/bin/env bash
# Debian packages the project needs at run time: libusb for open3d, chromium for the browser tests.
# Installs only what is missing; needs root (or sudo) the first time.
set -euo pipefail
need=()
for pkg in libusb-1.0-0 chromium; do
  dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || need+=("$pkg")
done
[ ${#need[@]} -eq 0 ] && exit 0
echo "installing Debian packages: ${need[*]}"
SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${need[@]}"
