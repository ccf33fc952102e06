#!/usr/bin/env bash
# Installs the ROS 2 side of the bridge's tests, Eclipse Cyclone DDS's Python binding from
# PyPI, into a venv under the build directory, and prints the venv's path (tests/peers/venv.sh
# does the work: idempotent, safe from parallel tests).
#
#   tests/peers/cyclonedds/setup.sh
set -euo pipefail
exec "$(dirname "$0")/../venv.sh" cyclonedds cyclonedds==11.0.1
