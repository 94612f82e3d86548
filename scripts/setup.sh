#!/usr/bin/env bash
# Install system libraries and setsynth (with its test and plot extras) on Debian/Ubuntu.
set -euo pipefail
cd "$(dirname "$0")/.."
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
if command -v apt-get >/dev/null 2>&1; then
  if ! dpkg -s libcdd-dev libgmp-dev >/dev/null 2>&1; then
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libcdd-dev libgmp-dev >/dev/null
  fi
fi
python3 -m pip install -q --disable-pip-version-check -e ".[test,plot,campaign]"
