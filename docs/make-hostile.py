#!/usr/bin/env python3
"""Measures every hostile or merely huge file input of the security review, through the real
binaries: the wall time, the peak memory (max RSS of the process) and the exit code of each,
and the first line of what it said. The goal: each ends within 10 s and 256 MB with a clear
error and its own exit code (2: an input that cannot be used).

Usage:  cargo build --release --workspace && python3 docs/make-hostile.py

Writes its inputs into a scratch directory under /tmp (about 210 MB, removed at the end).
Python standard library only.
"""
import os
import shutil
import struct
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
BIN = os.path.join(HERE, "..", "target", "release")
MAGIC = b"\x89MCAP0\r\n"


def nested(depth):
    return '<robot name="r">' + "<a>" * depth + "</a>" * depth + "</robot>"


def joints(n, tip_ok=True):
    parts = ['<robot name="r"><link name="a"/><link name="tip"/>']
    for i in range(n):
        parts.append(f'<link name="x{i}"/><joint name="f{i}" type="fixed"><parent link="a"/>'
                     f'<child link="x{i}"/></joint>')
    parts.append('<joint name="j" type="revolute"><parent link="a"/><child link="tip"/>'
                 '<axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1"/></joint></robot>')
    return "".join(parts)


def nan_origin():
    return ('<robot name="r"><link name="a"/><link name="tip"/><joint name="j" type="revolute">'
            '<parent link="a"/><child link="tip"/><origin xyz="nan 0 inf" rpy="0 0 0"/>'
            '<axis xyz="0 0 1"/><limit lower="-1" upper="1" velocity="1"/></joint></robot>')


def zstd_zeros(total, block=1 << 17):
    """A zstd frame of `total` zero bytes as RLE blocks (4 bytes per 128 KiB)."""
    out = struct.pack("<I", 0xFD2FB528) + bytes([0b11000000, 7 << 3]) + struct.pack("<Q", total)
    n = total // block
    for i in range(n):
        out += struct.pack("<I", (1 if i == n - 1 else 0) | (1 << 1) | (block << 3))[:3] + b"\0"
    return out


def bomb_mcap():
    """One zstd chunk that unpacks to 2 GiB (of zeros: RLE blocks, 67 KB in all)."""
    size = 2 << 30
    frame = zstd_zeros(size)
    body = (struct.pack("<QQQI", 0, 0, size, 0) + struct.pack("<I", 4) + b"zstd"
            + struct.pack("<Q", len(frame)) + frame)
    chunk = bytes([6]) + struct.pack("<Q", len(body)) + body
    header = bytes([1]) + struct.pack("<Q", 8) + b"\0" * 8
    return MAGIC + header + chunk + MAGIC


def main():
    jservo = os.path.join(BIN, "jservo")
    jservod = os.path.join(BIN, "jservod")
    d = tempfile.mkdtemp(prefix="jservo-hostile-")
    try:
        files = {}

        def put(name, text):
            path = os.path.join(d, name)
            with open(path, "wb") as f:
                f.write(text.encode() if isinstance(text, str) else text)
            files[name] = path
            return path

        put("nested-100k.urdf", nested(100_000))
        put("nested-7MB.urdf", nested(1_000_000))
        with open(os.path.join(d, "huge-200MB.urdf"), "wb") as f:
            f.write(b"<robot name='r'>" + b" " * (200 << 20) + b"</robot>")
        files["huge-200MB.urdf"] = os.path.join(d, "huge-200MB.urdf")
        put("joints-100k.urdf", joints(100_000))
        put("joints-20k.urdf", joints(20_000))
        put("nan-origin.urdf", nan_origin())
        put("bomb.mcap", bomb_mcap())
        put("huge.toml", "# " + "x" * (2 << 20) + "\n")
        cases = [
            ("URDF nested 100,000 deep (0.7 MB)", [jservo, "sim", "--robot-model",
                                                  files["nested-100k.urdf"], "--tip-link", "tip"]),
            ("the same, to jservod", [jservod, "--robot", "hostile", "--robot-model",
                                      files["nested-100k.urdf"], "--tip-link", "tip"]),
            ("URDF nested 1,000,000 deep (7 MB)", [jservo, "sim", "--robot-model",
                                                  files["nested-7MB.urdf"], "--tip-link", "tip"]),
            ("URDF of 200 MB", [jservo, "sim", "--robot-model", files["huge-200MB.urdf"],
                                "--tip-link", "tip"]),
            ("URDF of 100,000 off-path joints (14 MB)",
             [jservo, "sim", "--robot-model", files["joints-100k.urdf"], "--tip-link", "tip"]),
            ("URDF of 20,000 off-path joints (2.8 MB): loads",
             [jservo, "sim", "--robot-model", files["joints-20k.urdf"], "--tip-link", "tip",
              "--duration", "0.1"]),
            ("URDF with NaN and inf origins", [jservo, "sim", "--robot-model",
                                               files["nan-origin.urdf"], "--tip-link", "tip"]),
            ("MCAP: one zstd chunk of 2 GiB (67 KB), replay", [jservo, "replay",
                                                              files["bomb.mcap"]]),
            ("the same, plot", [jservo, "plot", files["bomb.mcap"], "--out",
                                os.path.join(d, "plots")]),
            ("/dev/zero as a recording (replay)", [jservo, "replay", "/dev/zero"]),
            ("/dev/zero as a recording (plot)", [jservo, "plot", "/dev/zero"]),
            ("/dev/zero as a config (jservod)", [jservod, "--config", "/dev/zero"]),
            ("/dev/zero as a config (up)", [jservo, "up", "--config", "/dev/zero"]),
            ("/dev/zero as a URDF", [jservo, "sim", "--robot-model", "/dev/zero",
                                     "--tip-link", "tip"]),
            ("a 2 MB config", [jservod, "--config", files["huge.toml"]]),
        ]
        print(f"| input | exit | wall | peak RSS | says |")
        print("|---|---|---|---|---|")
        worst_wall = worst_rss = 0.0
        for label, args in cases:
            t = time.perf_counter()
            # GNU time reports the program's own peak RSS (this script's memory, which a
            # forked child would share until it executes, is not counted).
            rss_file = os.path.join(d, "rss")
            p = subprocess.run(["/usr/bin/time", "-f", "%M", "-o", rss_file, *args],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, timeout=120)
            wall = time.perf_counter() - t
            err = p.stderr
            rss_mb = int(open(rss_file).read().split()[-1]) / 1024
            worst_wall, worst_rss = max(worst_wall, wall), max(worst_rss, rss_mb)
            says = next((l for l in err.decode(errors="replace").splitlines()
                         if "error" in l or "No config" not in l), "").strip()
            says = says.replace("|", "/")[:150]
            print(f"| {label} | {p.returncode} | {wall:.2f} s | {rss_mb:.0f} MB | {says} |")
        print(f"\nslowest {worst_wall:.2f} s, largest {worst_rss:.0f} MB "
              f"(goal: within 10 s and 256 MB each)")
    finally:
        shutil.rmtree(d, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
