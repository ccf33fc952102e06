#!/usr/bin/env bash
# Installs a test peer from PyPI into a venv under the build directory, and prints the venv's
# path: franka-sim (the FCI protocol on MuJoCo, the robot the FR3 adapter is tested against)
# or pylibfranka (Franka's official Python client, the cross-check; it needs numpy 2, which
# franka-sim's pin excludes, hence a venv of its own). Idempotent and safe to run from
# parallel tests: a venv whose stamp names this version is reused, and one install at a time
# holds the lock.
#
#   tests/peers/franka-sim/setup.sh [franka-sim|pylibfranka]     (default: franka-sim)
#
# Needs python3 with venv and network access to PyPI (CI has both; as root on Debian a
# missing venv module is installed with apt-get).
set -euo pipefail
cd "$(dirname "$0")/../../.."
PEER=${1:-franka-sim}
case "$PEER" in
    franka-sim) PACKAGE=franka-sim==1.1.7 ;;
    pylibfranka) PACKAGE=pylibfranka==0.21.3 ;;
    *) echo "unknown peer $PEER (franka-sim or pylibfranka)" >&2; exit 2 ;;
esac
VENV=${CARGO_TARGET_DIR:-target}/peers/$PEER
mkdir -p "$(dirname "$VENV")"
exec 9>"$VENV.lock"
flock 9
STAMP="$VENV/.installed-${PACKAGE/==/-}"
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
    "$VENV/bin/pip" install --quiet --disable-pip-version-check "$PACKAGE" >&2
    touch "$STAMP"
fi
cd "$VENV" && pwd
