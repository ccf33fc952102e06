#!/usr/bin/env python3
"""Measures whether a flood of connections from other users can delay the owner's e-stop:
the wall time of `jservo stop` (a whole process, as the owner runs it) over N stops, first
with nobody else connected, then while an outsider holds T idle TCP connections to the
Foxglove port and a read-only member of the operators' group holds U silent connections to
the operators' socket, reconnecting whenever the daemon hangs up on one. Then checks that the
live view serves a WebSocket client again, with no restart. Each stop is followed by a
`jservo release` (not timed).

Usage (as root: it creates two users and a group, and removes them at the end):
    cargo build --release --workspace && python3 docs/make-flood.py [--stops 200]
        [--tcp 20000] [--unix 100] [--tcp-reconnect]

Prints a table of p50, p99 and max of the stop's latency in both phases and their ratio, and
the listeners' counters from `jservo status --json`. Python standard library only.
"""
import argparse
import base64
import json
import os
import pwd
import socket
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
BIN = os.path.join(HERE, "..", "target", "release")


def jservo(*args, check=True):
    out = subprocess.run([os.path.join(BIN, "jservo"), *args], capture_output=True, text=True)
    if check and out.returncode != 0:
        sys.exit(f"jservo {' '.join(args)} failed ({out.returncode}): {out.stderr}")
    return out


def timed_stops(robot, n):
    """Seconds each `jservo stop` took; every one must be answered."""
    times = []
    for _ in range(n):
        t = time.perf_counter()
        out = jservo("stop", "--robot", robot, check=False)
        times.append(time.perf_counter() - t)
        if out.returncode != 0 or "stopped" not in out.stdout:
            sys.exit(f"a stop was not answered ({out.returncode}): {out.stderr}")
        jservo("release", "--robot", robot)
    return times


def pct(xs, q):
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q * (len(xs) - 1))))]


def live_view_answers(port):
    """Whether a WebSocket client of the Foxglove subprotocol gets the server's hello."""
    key = base64.b64encode(os.urandom(16)).decode()
    try:
        s = socket.create_connection(("127.0.0.1", port), timeout=5)
        s.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
                   f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                   "Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n")
                  .encode())
        got = b""
        while b"serverInfo" not in got and len(got) < 65536:
            chunk = s.recv(4096)
            if not chunk:
                break
            got += chunk
        s.close()
        return got.startswith(b"HTTP/1.1 101") and b"serverInfo" in got
    except OSError:
        return False


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stops", type=int, default=200)
    ap.add_argument("--tcp", type=int, default=20000)
    ap.add_argument("--unix", type=int, default=100)
    ap.add_argument("--tcp-reconnect", action="store_true",
                    help="the outsider reconnects each TCP connection the daemon closes")
    a = ap.parse_args()
    if os.geteuid() != 0:
        sys.exit("run as root: the flood comes from users this script creates")
    tag = f"jsvf{os.getpid()}"
    group, member, outsider = f"{tag}g", f"{tag}m", f"{tag}o"
    robot = f"flood{os.getpid()}"
    run_dir = f"/tmp/{tag}-run"
    subprocess.run(["groupadd", group], check=True)
    subprocess.run(["useradd", "-M", "-N", "-s", "/usr/sbin/nologin", "-G", group, member],
                   check=True)
    subprocess.run(["useradd", "-M", "-N", "-s", "/usr/sbin/nologin", outsider], check=True)
    floods = []
    try:
        jservo("up", "--robot", robot, "--run-dir", run_dir, "--foxglove", "127.0.0.1:0",
               "--group", group)
        log = open(os.path.join(run_dir, "jservod.log")).read()
        port = int(log.split("ws://127.0.0.1:")[1].split(" ")[0])
        before = timed_stops(robot, a.stops)

        def hold(user, args):
            pw = pwd.getpwnam(user)
            p = subprocess.Popen(["setpriv", f"--reuid={pw.pw_uid}", f"--regid={pw.pw_gid}",
                                  "--init-groups", os.path.join(BIN, "jservo-hold-connections"),
                                  *args], stdout=subprocess.PIPE, text=True)
            line = p.stdout.readline()
            if not line.startswith("held "):
                sys.exit(f"the flood did not start: {line!r}")
            floods.append(p)
            return int(line.split()[1])

        ops_socket = None
        for line in log.splitlines():
            if "operators of group" in line:
                ops_socket = line.split(" through ")[1].split(" ")[0]
        held_tcp = hold(outsider, ["tcp", f"127.0.0.1:{port}", str(a.tcp)]
                        + (["--reconnect"] if a.tcp_reconnect else []))
        held_unix = hold(member, ["unix", ops_socket, str(a.unix), "--reconnect"])
        during = timed_stops(robot, a.stops)
        status = json.loads(jservo("status", "--json", "--robot", robot).stdout)
        for p in floods:
            p.kill()
            p.wait()
        floods.clear()
        deadline = time.time() + 30
        back = False
        while time.time() < deadline and not back:
            back = live_view_answers(port)
            time.sleep(0.2)
        ms = lambda x: f"{x * 1e3:.1f}"
        print(f"owner's `jservo stop`, {a.stops} stops per phase, wall time (ms)\n")
        print("| phase | p50 | p99 | max |")
        print("|---|---|---|---|")
        print(f"| nobody else connected | {ms(pct(before, .5))} | {ms(pct(before, .99))} | "
              f"{ms(max(before))} |")
        print(f"| {held_tcp} TCP connections held by an outsider"
              f"{' (reconnecting)' if a.tcp_reconnect else ''}, {held_unix} silent ones by a "
              f"member (reconnecting) | {ms(pct(during, .5))} | {ms(pct(during, .99))} | "
              f"{ms(max(during))} |")
        print(f"\np99 ratio (flood / none): {pct(during, .99) / pct(before, .99):.2f}; "
              f"p50 ratio: {pct(during, .5) / pct(before, .5):.2f}")
        print(f"every stop answered: yes ({2 * a.stops} of {2 * a.stops})")
        print(f"live view serves a client after the flood: {'yes' if back else 'NO'}")
        print(f"listeners during the flood: {json.dumps(status['listeners'])}")
    finally:
        for p in floods:
            p.kill()
        jservo("down", "--robot", robot, "--run-dir", run_dir, check=False)
        subprocess.run(["userdel", member], capture_output=True)
        subprocess.run(["userdel", outsider], capture_output=True)
        subprocess.run(["groupdel", group], capture_output=True)


if __name__ == "__main__":
    main()
