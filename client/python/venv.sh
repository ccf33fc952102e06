#!/usr/bin/env bash
# Builds the Python package into a venv of the build directory and prints the venv's path:
# maturin, pytest, numpy and matplotlib from PyPI (once; a venv whose stamp names these
# versions is reused), then `maturin develop` of this crate (cargo's incremental build: quick
# when nothing changed). Safe from parallel callers: one at a time holds the lock.
#
#   client/python/venv.sh            # the test build (cargo's dev profile)
#   client/python/venv.sh --release  # for benchmarks
#
# Needs python3 (3.9 or later) with venv, and PyPI. The crate builds in a target directory of
# its own, so a `cargo test` that runs this does not wait on its own build's lock.
set -euo pipefail
cd "$(dirname "$0")"
ROOT=$(cd ../.. && pwd)
TARGET=${CARGO_TARGET_DIR:-$ROOT/target}
PROFILE=dev
[ "${1:-}" = --release ] && PROFILE=release
VENV=$TARGET/python/venv-$PROFILE
TOOLS="maturin==1.16.0 pytest==9.2.0 numpy==2.4.6 matplotlib==3.11.2"
mkdir -p "$TARGET/python"
exec 9>"$VENV.lock"
flock 9
STAMP="$VENV/.installed-$(echo "$TOOLS" | tr ' =' '_-')"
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
    # shellcheck disable=SC2086
    "$VENV/bin/pip" install --quiet --disable-pip-version-check $TOOLS >&2
    touch "$STAMP"
fi
ARGS=()
[ "$PROFILE" = release ] && ARGS+=(--release)
# maturin finds the venv from VIRTUAL_ENV; its cargo builds in a directory of its own.
VIRTUAL_ENV=$VENV CARGO_TARGET_DIR=$TARGET/python/build \
    "$VENV/bin/maturin" develop --quiet "${ARGS[@]}" >&2 2>&1 || {
    echo "maturin develop failed" >&2
    exit 1
}
echo "$VENV"
