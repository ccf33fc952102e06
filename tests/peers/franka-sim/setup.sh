#!/usr/bin/env bash
# Installs a test peer from PyPI into a venv under the build directory, and prints the venv's
# path: franka-sim (the FCI protocol on MuJoCo, the robot the FR3 adapter is tested against)
# or pylibfranka (Franka's official Python client, the cross-check; it needs numpy 2, which
# franka-sim's pin excludes, hence a venv of its own). Idempotent and safe to run from
# parallel tests (tests/peers/venv.sh does the work).
#
#   tests/peers/franka-sim/setup.sh [franka-sim|pylibfranka]     (default: franka-sim)
#
# Needs python3 with venv and network access to PyPI (CI has both; as root on Debian a
# missing venv module is installed with apt-get).
set -euo pipefail
PEER=${1:-franka-sim}
case "$PEER" in
    franka-sim) PACKAGE=franka-sim==1.1.7 ;;
    pylibfranka) PACKAGE=pylibfranka==0.21.3 ;;
    *) echo "unknown peer $PEER (franka-sim or pylibfranka)" >&2; exit 2 ;;
esac
exec "$(dirname "$0")/../venv.sh" "$PEER" "$PACKAGE"
