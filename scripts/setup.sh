#!/usr/bin/env bash
# Set up setsynth on Debian/Ubuntu with the system Python 3 (PEP 668 safe: nothing is installed
# into the system interpreter).
#
#  1. apt-get installs what is missing: libcdd-dev, libgmp-dev (pycddlib links cddlib and GMP),
#     gcc and python3-dev (pycddlib ships no Linux wheel: it is compiled), python3-venv.
#  2. Creates the project virtual environment .venv/ at the repository root with the system
#     interpreter (/usr/bin/python3; override with PYTHON=...).
#  3. Installs setsynth into it, editable, with the extras engine, test, plot, campaign, dev and fast.
#
# Idempotent: a second run checks the system packages and, if pyproject.toml has not changed
# since the last install, stops there.
set -euo pipefail
cd "$(dirname "$0")/.."

VENV=".venv"
EXTRAS="engine,test,plot,campaign,dev,fast"
if [ -z "${PYTHON:-}" ]; then
  if [ -x /usr/bin/python3 ]; then PYTHON=/usr/bin/python3; else PYTHON="$(command -v python3 || true)"; fi
fi

# ---------------------------------------------------------------- 1. system packages
if command -v apt-get >/dev/null 2>&1 && command -v dpkg-query >/dev/null 2>&1; then
  pyver="$("$PYTHON" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null || true)"
  installed() { [ "$(dpkg-query -W -f='${Status}' "$1" 2>/dev/null || true)" = "install ok installed" ]; }
  # python3-venv is the generic name (Debian 12 and Ubuntu 24.04); pythonX.Y-venv / -dev are the
  # packages of the interpreter actually used, added only when apt knows them.
  want=(libcdd-dev libgmp-dev gcc libc6-dev python3-dev python3-venv)
  if [ -z "$PYTHON" ]; then want+=(python3); PYTHON=/usr/bin/python3; fi   # a minimal image
  versioned=()
  if [ -n "$pyver" ]; then versioned=("python${pyver}-venv" "python${pyver}-dev"); fi
  missing=()
  for p in "${want[@]}" "${versioned[@]}"; do installed "$p" || missing+=("$p"); done
  if [ "${#missing[@]}" -gt 0 ]; then
    SUDO=()
    if [ "$(id -u)" -ne 0 ]; then
      if command -v sudo >/dev/null 2>&1; then
        SUDO=(sudo)
      else
        echo "setup: missing system packages, run as root: apt-get install ${missing[*]}" >&2
        exit 1
      fi
    fi
    echo "setup: apt-get install ${missing[*]}" >&2
    "${SUDO[@]}" apt-get update -qq
    install=()
    for p in "${missing[@]}"; do
      if apt-cache show "$p" >/dev/null 2>&1; then install+=("$p"); fi
    done
    if [ "${#install[@]}" -gt 0 ]; then
      "${SUDO[@]}" env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends \
        "${install[@]}" >/dev/null
    fi
  fi
else
  echo "setup: no apt-get here; install cddlib and GMP development files, a C compiler and the" \
       "Python headers yourself (see README)" >&2
fi

if [ -z "$PYTHON" ] || ! "$PYTHON" -c "import sys; sys.exit(sys.version_info < (3, 10))" >/dev/null 2>&1; then
  echo "setup: no working python3 found (install python3 >= 3.10, or set PYTHON=/path/to/python3)" >&2
  exit 1
fi

# ---------------------------------------------------------------- 2. the project venv
if [ ! -x "$VENV/bin/python" ] || ! "$VENV/bin/python" -c "import sys" >/dev/null 2>&1; then
  echo "setup: creating $VENV with $PYTHON ($("$PYTHON" --version 2>&1))" >&2
  rm -rf "$VENV"
  "$PYTHON" -m venv "$VENV"
fi

# ---------------------------------------------------------------- 3. setsynth and its extras
stamp="$VENV/.setsynth-install"
key="$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -d' ' -f1) $EXTRAS"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$key" ] && [ -x "$VENV/bin/setsynth" ]; then
  exit 0                                             # up to date (the install is editable)
fi
rm -f "$stamp"
"$VENV/bin/python" -m pip install -q --disable-pip-version-check --upgrade pip \
  || echo "setup: could not upgrade pip inside $VENV; going on with $("$VENV/bin/python" -m pip --version)" >&2
"$VENV/bin/python" -m pip install -q --disable-pip-version-check -e ".[$EXTRAS]"
echo "$key" > "$stamp"
echo "setup: setsynth installed in $VENV (activate: . $VENV/bin/activate)" >&2
