"""The ROS 2 side of jservo's bridge tests: Eclipse Cyclone DDS (its Python binding), with the
ROS 2 messages declared as IDL structs under the DDS names every ROS 2 middleware gives them
(topic `/a/b` is `rt/a/b`, type `pkg/msg/T` is `pkg::msg::dds_::T_`). Written for the tests;
no ROS installation is involved.

    peer.py echo TOPIC TYPE [--count N] [--timeout S] [--best-effort]
        prints each sample as one JSON line, exits after N samples (0 on success, 1 on timeout)
    peer.py pub TOPIC TYPE JSON [--rate HZ] [--count N] [--stamp-now]
        publishes the message JSON (fields as in the .msg file) N times at HZ; --stamp-now sets
        header.stamp to the time of each sending
    peer.py flood TOPIC TYPE JSON [--rate HZ] [--seconds S] [--best-effort]
        publishes the message JSON as fast as it can, up to HZ, for S seconds, and prints one
        JSON line: how many it sent and at what rate
    peer.py commands TOPIC N [--rate HZ] [--seconds S]
        publishes zero velocity commands for N joints (Float64MultiArray, reliable) at HZ for S
        seconds, numbered and stamped in their label as jservo-plant does (`velocity seq=K
        sent_ns=T`, T = CLOCK_MONOTONIC at the write): a Cyclone baseline for robot.py's
        latency figures
    peer.py graph NODE {humble,jazzy} [--timeout S]
        reads ros_discovery_info (rmw_dds_common/ParticipantEntitiesInfo, its Gid in the
        distribution's size) until the node NODE (/namespace/name) is in it, and prints one JSON
        line: its namespace, name, the hex ids of its readers and writers and of its
        participant, and every publication and subscription Cyclone discovered (topic, id,
        participant id), for the test to match against
"""

import argparse
import json
import sys
import time
from dataclasses import dataclass, fields, is_dataclass, asdict
from typing import get_type_hints

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, int8, int32, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = None
    frame_id: str = ""


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header = None
    name: sequence[str] = None
    position: sequence[float64] = None
    velocity: sequence[float64] = None
    effort: sequence[float64] = None


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = None
    orientation: Quaternion = None


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = None
    pose: Pose = None


@dataclass
class PointStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PointStamped_"):
    header: Header = None
    point: Point = None


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = None
    angular: Vector3 = None


@dataclass
class TwistStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    header: Header = None
    twist: Twist = None


@dataclass
class MultiArrayDimension(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayDimension_"):
    label: str = ""
    size: uint32 = 0
    stride: uint32 = 0


@dataclass
class MultiArrayLayout(IdlStruct, typename="std_msgs::msg::dds_::MultiArrayLayout_"):
    dim: sequence[MultiArrayDimension] = None
    data_offset: uint32 = 0


@dataclass
class Float64MultiArray(IdlStruct, typename="std_msgs::msg::dds_::Float64MultiArray_"):
    layout: MultiArrayLayout = None
    data: sequence[float64] = None


@dataclass
class Int8(IdlStruct, typename="std_msgs::msg::dds_::Int8_"):
    data: int8 = 0


@dataclass
class Empty(IdlStruct, typename="std_msgs::msg::dds_::Empty_"):
    structure_needs_at_least_one_member: uint8 = 0


@dataclass
class KeyValue(IdlStruct, typename="diagnostic_msgs::msg::dds_::KeyValue_"):
    key: str = ""
    value: str = ""


@dataclass
class DiagnosticStatus(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticStatus_"):
    level: uint8 = 0
    name: str = ""
    message: str = ""
    hardware_id: str = ""
    values: sequence[KeyValue] = None


@dataclass
class DiagnosticArray(IdlStruct, typename="diagnostic_msgs::msg::dds_::DiagnosticArray_"):
    header: Header = None
    status: sequence[DiagnosticStatus] = None


TYPES = {t.__name__: t for t in [JointState, PoseStamped, PointStamped, TwistStamped,
                                  Float64MultiArray, Int8, Empty, DiagnosticArray]}


def build(cls, value):
    """The dataclass `cls` from a JSON value, nested fields and sequences included; missing
    fields take their defaults (empty for sequences and structs)."""
    hints = get_type_hints(cls, include_extras=True)
    kwargs = {}
    for f in fields(cls):
        t = hints[f.name]
        v = value.get(f.name) if isinstance(value, dict) else None
        meta = getattr(t, "__metadata__", None)
        sub = getattr(meta[0], "subtype", None) if meta else None
        if isinstance(t, type) and is_dataclass(t):
            kwargs[f.name] = build(t, v or {})
        elif sub is not None:
            items = v or []
            if is_dataclass(sub):
                kwargs[f.name] = [build(sub, x) for x in items]
            else:
                kwargs[f.name] = [float(x) if sub is float64 else x for x in items]
        elif v is None:
            kwargs[f.name] = f.default
        elif t is float64:
            kwargs[f.name] = float(v)
        else:
            kwargs[f.name] = v
    return cls(**kwargs)


def graph_types(size):
    """ParticipantEntitiesInfo with its Gid of `size` bytes (24: Humble, 16: Iron and later).
    Declared without defaults: Cyclone's type builder refuses a defaulted array."""
    @dataclass
    class Gid(IdlStruct, typename="rmw_dds_common::msg::dds_::Gid_"):
        data: array[uint8, size]

    @dataclass
    class NodeEntitiesInfo(IdlStruct, typename="rmw_dds_common::msg::dds_::NodeEntitiesInfo_"):
        node_namespace: str
        node_name: str
        reader_gid_seq: sequence[Gid]
        writer_gid_seq: sequence[Gid]

    @dataclass
    class ParticipantEntitiesInfo(IdlStruct,
                                  typename="rmw_dds_common::msg::dds_::ParticipantEntitiesInfo_"):
        gid: Gid
        node_entities_info_seq: sequence[NodeEntitiesInfo]

    return ParticipantEntitiesInfo


def graph(a):
    """peer.py graph: the node's entry on ros_discovery_info, and what discovery saw."""
    from cyclonedds.builtin import (BuiltinDataReader, BuiltinTopicDcpsPublication,
                                    BuiltinTopicDcpsSubscription)
    dp = DomainParticipant(a.domain)
    cls = graph_types(24 if a.type == "humble" else 16)
    topic = Topic(dp, "ros_discovery_info", cls)
    q = Qos(Policy.Reliability.Reliable(100_000_000), Policy.Durability.TransientLocal,
            Policy.History.KeepLast(1))
    reader = DataReader(dp, topic, qos=q)
    pubs = BuiltinDataReader(dp, BuiltinTopicDcpsPublication)
    subs = BuiltinDataReader(dp, BuiltinTopicDcpsSubscription)
    ns, _, name = a.topic.rpartition("/")
    ns = ns or "/"
    seen = {"publications": {}, "subscriptions": {}}
    found, until = None, time.time() + a.timeout
    while time.time() < until:
        for kind, r in (("publications", pubs), ("subscriptions", subs)):
            for e in r.take(N=64):
                seen[kind][e.key.hex] = {"topic": e.topic_name, "participant": e.participant_key.hex}
        for s in reader.take(N=16):
            if not isinstance(s, cls):
                continue
            for n in s.node_entities_info_seq:
                if (n.node_namespace, n.node_name) == (ns, name):
                    found = (s, n)
        if found:
            # Discovery of the node's endpoints may lag its entry: wait until each is seen.
            hex16 = lambda seq: {bytes(g.data[:16]).hex() for g in seq}  # noqa: E731
            if hex16(found[1].writer_gid_seq) <= set(seen["publications"]) and \
                    hex16(found[1].reader_gid_seq) <= set(seen["subscriptions"]):
                break
        time.sleep(0.01)
    if not found:
        print(f"timeout: no node {a.topic} on ros_discovery_info", file=sys.stderr)
        return 1
    s, n = found
    hexes = lambda seq: [bytes(g.data).hex() for g in seq]
    print(json.dumps({
        "namespace": n.node_namespace, "name": n.node_name,
        "participant": bytes(s.gid.data).hex(),
        "readers": hexes(n.reader_gid_seq), "writers": hexes(n.writer_gid_seq),
        **seen,
    }), flush=True)
    return 0


def commands(a):
    """peer.py commands: stamped zero commands, as jservo-plant ros2 publishes them."""
    dp = DomainParticipant(a.domain)
    writer = DataWriter(dp, Topic(dp, "rt" + a.topic, Float64MultiArray), qos=qos(False))
    until = time.time() + a.timeout
    while not writer.get_matched_subscriptions() and time.time() < until:
        time.sleep(0.01)
    n = int(a.type)
    period = 1.0 / a.rate
    start = time.monotonic()
    for k in range(1, int(a.seconds * a.rate) + 1):
        pause = start + k * period - time.monotonic()
        if pause > 0:
            time.sleep(pause)
        label = f"velocity seq={k} sent_ns={time.monotonic_ns()}"
        writer.write(Float64MultiArray(
            layout=MultiArrayLayout(dim=[MultiArrayDimension(label=label, size=n, stride=n)],
                                    data_offset=0),
            data=[0.0] * n))
    time.sleep(0.2)
    return 0


def qos(best_effort):
    reliability = Policy.Reliability.BestEffort if best_effort else Policy.Reliability.Reliable(100_000_000)
    return Qos(reliability, Policy.Durability.Volatile, Policy.History.KeepLast(10))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("mode", choices=["echo", "pub", "graph", "flood", "commands"])
    ap.add_argument("topic")
    ap.add_argument("type", help="the message type; for graph the distribution; for commands "
                    "the joint count")
    ap.add_argument("message", nargs="?")
    ap.add_argument("--count", type=int, default=1)
    ap.add_argument("--timeout", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=10.0)
    ap.add_argument("--best-effort", action="store_true")
    ap.add_argument("--stamp-now", action="store_true")
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--seconds", type=float, default=3.0)
    a = ap.parse_args()
    if a.mode == "graph":
        return graph(a)
    if a.mode == "commands":
        return commands(a)
    if a.type not in TYPES:
        ap.error(f"type {a.type}: one of {', '.join(sorted(TYPES))}")
    dp = DomainParticipant(a.domain)
    cls = TYPES[a.type]
    topic = Topic(dp, "rt" + a.topic, cls)
    if a.mode == "echo":
        reader = DataReader(dp, topic, qos=qos(a.best_effort))
        seen, until = 0, time.time() + a.timeout
        while seen < a.count:
            if time.time() > until:
                print(f"timeout after {seen} samples", file=sys.stderr)
                return 1
            for s in reader.take(N=16):
                if not isinstance(s, cls):
                    continue  # a writer gone (an invalid sample says so)
                print(json.dumps(asdict(s)), flush=True)
                seen += 1
            time.sleep(0.005)
        return 0
    writer = DataWriter(dp, topic, qos=qos(a.best_effort))
    if a.mode == "flood":
        until = time.time() + a.timeout
        while not writer.get_matched_subscriptions() and time.time() < until:
            time.sleep(0.01)
        sample = build(cls, json.loads(a.message or "{}"))
        sent, start = 0, time.monotonic()
        end = start + a.seconds
        while True:
            now = time.monotonic()
            if now >= end:
                break
            if sent < (now - start) * a.rate:
                writer.write(sample)
                sent += 1
        took = time.monotonic() - start
        print(json.dumps({"sent": sent, "rate_hz": sent / took}), flush=True)
        return 0
    # Wait for a reader to match (the bridge's), so the first samples are not lost.
    until = time.time() + a.timeout
    while not writer.get_matched_subscriptions() and time.time() < until:
        time.sleep(0.01)
    base = json.loads(a.message or "{}")
    for _ in range(a.count):
        if a.stamp_now:
            now = time.time()
            base.setdefault("header", {})["stamp"] = {"sec": int(now), "nanosec": int((now % 1) * 1e9)}
        writer.write(build(cls, base))
        time.sleep(1.0 / a.rate)
    time.sleep(0.2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
