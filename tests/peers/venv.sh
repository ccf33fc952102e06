#!/usr/bin/env bash
# Installs PACKAGEs from PyPI into the venv NAME under the build directory, and prints the
# venv's path. Idempotent and safe from parallel tests: a venv whose stamp names these package
# versions is reused, and one install at a time holds the lock. The peers' setup.sh scripts and
# client/python/venv.sh call it.
#
#   tests/peers/venv.sh NAME PACKAGE==VERSION...
#
# Needs python3 with venv and network access to PyPI (as root on Debian a missing venv module
# is installed with apt-get).
set -euo pipefail
cd "$(dirname "$0")/../.."
NAME=$1
shift
PACKAGES=("$@")
VENV=${CARGO_TARGET_DIR:-target}/peers/$NAME
mkdir -p "$(dirname "$VENV")"
exec 9>"$VENV.lock"
flock 9
STAMP="$VENV/.installed-$(IFS=_; echo "${PACKAGES[*]/==/-}")"
if [ ! -f "$STAMP" ]; then
    rm -rf "$VENV"
    if ! python3 -m venv "$VENV" 2>/dev/null; then
        if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
            apt-get install -y -qq python3-venv >/dev/null
            rm -rf "$VENV"
            python3 -m venv "$VENV"
        else
            echo "python3 -m venv failed: install python3-venv (Debian) and run again" >&2
            exit 1
        fi
    fi
    "$VENV/bin/pip" install --quiet --disable-pip-version-check "${PACKAGES[@]}" >&2
    touch "$STAMP"
fi
cd "$VENV" && pwd
