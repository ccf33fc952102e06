#!/usr/bin/env bash
# Builds the Python package into a venv of the build directory and prints the venv's path:
# maturin, pytest, numpy and matplotlib from PyPI (by tests/peers/venv.sh: once, then reused),
# then `maturin develop` of this crate (cargo's incremental build: quick when nothing changed).
#
#   client/python/venv.sh            # the test build (cargo's dev profile): target/peers/python-dev
#   client/python/venv.sh --release  # for benchmarks: target/peers/python-release
#
# Needs python3 (3.9 or later) with venv, and PyPI. The crate builds in a target directory of
# its own, so a `cargo test` that runs this does not wait on its own build's lock.
set -euo pipefail
cd "$(dirname "$0")"
ROOT=$(cd ../.. && pwd)
TARGET=${CARGO_TARGET_DIR:-$ROOT/target}
PROFILE=dev
[ "${1:-}" = --release ] && PROFILE=release
VENV=$("$ROOT/tests/peers/venv.sh" "python-$PROFILE" \
    maturin==1.16.0 pytest==9.2.0 numpy==2.4.6 matplotlib==3.11.2)
ARGS=()
[ "$PROFILE" = release ] && ARGS+=(--release)
# One build at a time into this venv (the install above holds its own lock only while it runs).
exec 9>"$VENV.build.lock"
flock 9
# maturin finds the venv from VIRTUAL_ENV; its cargo builds in a directory of its own.
VIRTUAL_ENV=$VENV CARGO_TARGET_DIR=$TARGET/python/build \
    "$VENV/bin/maturin" develop --quiet "${ARGS[@]}" >&2 2>&1 || {
    echo "maturin develop failed" >&2
    exit 1
}
echo "$VENV"
