#!/usr/bin/env bash
# Installs the franka-sim test peer from PyPI into a venv under the build directory, and
# prints the venv's path. Idempotent and safe to run from parallel tests: a venv whose stamp
# names this version is reused, and one install at a time holds the lock.
#
#   tests/peers/franka-sim/setup.sh [VENV]     (default: target/peers/franka-sim)
#
# Needs python3 with venv and network access to PyPI (CI has both; as root on Debian a
# missing venv module is installed with apt-get).
set -euo pipefail
cd "$(dirname "$0")/../../.."
VERSION=1.1.7
VENV=${1:-${CARGO_TARGET_DIR:-target}/peers/franka-sim}
mkdir -p "$(dirname "$VENV")"
exec 9>"$VENV.lock"
flock 9
if [ ! -f "$VENV/.franka-sim-$VERSION" ]; then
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
    "$VENV/bin/pip" install --quiet --disable-pip-version-check "franka-sim==$VERSION" >&2
    touch "$VENV/.franka-sim-$VERSION"
fi
cd "$VENV" && pwd
