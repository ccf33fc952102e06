#!/usr/bin/env bash
# Prints the path of Cyclone DDS's `ddsperf` (Debian's cyclonedds-tools), installing the
# package with apt-get when it is missing and this runs as root. The latency benchmark
# (docs/make-ros2.py --latency) uses it as its baseline.
set -euo pipefail
if ! command -v ddsperf >/dev/null; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        apt-get install -y -qq cyclonedds-tools >/dev/null
    else
        echo "no ddsperf: install Debian's cyclonedds-tools (apt-get install cyclonedds-tools)" >&2
        exit 1
    fi
fi
command -v ddsperf
