"""Runs the franka-sim peer (the Franka FCI protocol, robot server version 10, on MuJoCo) on
loopback only, with both of its enforcements on: lost command packets and motion-limit
breaches abort the motion with the robot's own errors, as on the real FR3.

Usage (with the venv `setup.sh` made):
    <venv>/bin/python tests/peers/franka-sim/serve.py --port PORT [--host 127.x.y.z]
        [--mjcf plant/robots/fr3.xml]

The arm model is the project's own FR3 (no download: the package would otherwise fetch one).
It prints `franka-sim ready on HOST:PORT` once the command port listens; SIGINT or
SIGTERM stops it.
"""
import argparse
import logging
import os
import signal
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
DEFAULT_MJCF = os.path.join(HERE, "..", "..", "..", "plant", "robots", "fr3.xml")


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--port", type=int, required=True, help="the FCI command (TCP) port")
    ap.add_argument("--host", default="127.0.0.1",
                    help="a loopback address to listen on (127.x.y.z: libfranka, which always "
                         "uses port 1337, reaches one server per address)")
    ap.add_argument("--mjcf", default=DEFAULT_MJCF, help="the arm's MuJoCo model")
    ap.add_argument("--log-level", default="WARNING")
    ap.add_argument("--answer-version", type=int, default=10,
                    help="the protocol version its Connect reply names (franka-sim answers "
                         "10 whatever it simulates; another number tests a client's refusal)")
    a = ap.parse_args()
    os.environ["FR3_MJCF"] = os.path.abspath(a.mjcf)
    logging.basicConfig(level=a.log_level, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    from franka_sim.franka_sim_server import FrankaSimServer

    if not a.host.startswith("127."):
        sys.exit(f"--host {a.host}: loopback only (127.x.y.z)")
    server = FrankaSimServer(host=a.host, port=a.port, enable_vis=False,
                             enable_gripper=False, enforce_comm_constraints=True,
                             enforce_motion_limits=True)
    server.library_version = a.answer_version
    # Said once the port listens (franka-sim 1.1.7 binds it here, before the physics starts).
    bind = server._bind_listener

    def bound():
        bind()
        print(f"franka-sim ready on {a.host}:{a.port}", flush=True)

    server._bind_listener = bound

    def stop(*_):
        server.stop()
        sys.exit(0)

    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)
    server.start()


if __name__ == "__main__":
    main()
