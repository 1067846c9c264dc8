#!/usr/bin/env bash
# Install the system libraries this project needs when they are missing, on Debian, Ubuntu and
# Raspberry Pi OS: python3-venv (for .venv), and libgl1, libgomp1, libusb-1.0-0 (open3d will not
# import without them). Does nothing when all are present; uses sudo when not root.
set -euo pipefail

missing=()
have_lib() { ldconfig -p 2>/dev/null | grep -q "$1"; }
have_lib 'libGL\.so\.1'        || missing+=(libgl1)
have_lib 'libgomp\.so\.1'      || missing+=(libgomp1)
have_lib 'libusb-1\.0\.so\.0'  || missing+=(libusb-1.0-0)
python3 -c 'import venv, ensurepip' 2>/dev/null || missing+=(python3-venv)

if [ ${#missing[@]} -eq 0 ]; then
  exit 0
fi
echo "Installing system packages: ${missing[*]}"
if ! command -v apt-get >/dev/null; then
  echo "error: missing ${missing[*]} and no apt-get here; install them with your package manager" >&2
  exit 1
fi
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
$SUDO apt-get update -qq
DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
