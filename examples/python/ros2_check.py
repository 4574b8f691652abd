#!/usr/bin/env python3
"""Check dqdmp's ROS 2 mirror the way rmw_zenoh_cpp would see it, without ROS installed.

    python3 -m venv .venv
    .venv/bin/pip install eclipse-zenoh==1.10.2 rosbags==0.11.9 xxhash==3.6.0
    dqdmp mocap --ros2 --listen tcp/127.0.0.1:7447 &
    .venv/bin/python examples/python/ros2_check.py live --connect tcp/127.0.0.1:7447 \
        --topic /dqdmp/mocap/left/pose=geometry_msgs/msg/PoseStamped --count 20

Two checks, both against `rosbags` (an independent pure-Python ROS 2 serializer whose type
store ships the message definitions and computes RIHS01 hashes):

`vectors FILE`: FILE is a JSON list of messages with the CDR bytes dqdmp produced for each;
every message is rebuilt in rosbags and serialized, and the bytes must be equal.

`live`: behaves like an rmw_zenoh subscriber. It finds the publisher of each --topic by a
liveliness query on `@ros2_lv/**` (topic name, type, RIHS01 hash as rosbags computes it, QoS) and
the node token of the same session, subscribes to the data key
`<domain>/<topic>/<pkg>::msg::dds_::<Type>_/<hash>`, drops samples without rmw_zenoh's attachment
(sequence number, source timestamp, GID; the GID must be XXH3-128 of the publisher's token),
decodes each payload with rosbags and requires it to re-serialize to the same bytes.
With --compare-mocap NAMESPACE, every mocap PoseStamped must equal the dqdmp PoseSample with the
same publish time (decoded by subscribe_poses.py). Prints one JSON summary; exit 0 when every
topic delivered --count valid samples before --timeout, 1 otherwise.
"""

import argparse
import json
import math
import os
import sys
import threading
import time

import xxhash
import zenoh
import zenoh.ext
from rosbags.typesys import Stores, get_typestore

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from subscribe_poses import decode_pose_sample, translation  # noqa: E402

STORES = {"jazzy": Stores.ROS2_JAZZY, "humble": Stores.ROS2_HUMBLE}


def dds_name(ros_type):
    pkg, sub, name = ros_type.split("/")
    return f"{pkg}::{sub}::dds_::{name}_"


def type_hash(store, distro, ros_type):
    return "TypeHashNotSupported" if distro == "humble" else store.hash_rihs01(ros_type)


def build(store, spec):
    """A rosbags message from a vector's fields."""
    T = store.types
    Time = T["builtin_interfaces/msg/Time"]
    Header = T["std_msgs/msg/Header"]
    h = spec["header"]
    header = Header(stamp=Time(sec=h["sec"], nanosec=h["nanosec"]), frame_id=h["frame_id"])
    if spec["type"] == "geometry_msgs/msg/PoseStamped":
        p, o = spec["position"], spec["orientation"]
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](x=o[0], y=o[1], z=o[2], w=o[3]),
        )
        return T["geometry_msgs/msg/PoseStamped"](header=header, pose=pose)
    if spec["type"] == "sensor_msgs/msg/JointState":
        import numpy as np

        return T["sensor_msgs/msg/JointState"](
            header=header,
            name=list(spec["name"]),
            position=np.array(spec["position"], dtype=np.float64),
            velocity=np.array(spec["velocity"], dtype=np.float64),
            effort=np.array(spec["effort"], dtype=np.float64),
        )
    raise ValueError(f"unknown type {spec['type']}")


def check_vectors(args):
    store = get_typestore(STORES[args.distro])
    with open(args.file) as f:
        vectors = json.load(f)
    failures = []
    for i, v in enumerate(vectors):
        ours = bytes.fromhex(v["cdr_hex"])
        theirs = bytes(store.serialize_cdr(build(store, v), v["type"]))
        if ours != theirs:
            failures.append({"index": i, "ours": ours.hex(), "rosbags": theirs.hex()})
        if "type_hash" in v and v["type_hash"] != type_hash(store, args.distro, v["type"]):
            failures.append({"index": i, "hash": v["type_hash"]})
    print(json.dumps({"vectors": len(vectors), "failures": failures}))
    return 0 if vectors and not failures else 1


def parse_token(key):
    """An rmw_zenoh liveliness key as a dict (None if it is not one)."""
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != "@ros2_lv":
        return None
    tok = {
        "domain": int(parts[1]),
        "zid": parts[2],
        "nid": parts[3],
        "id": parts[4],
        "kind": parts[5],
        "enclave": parts[6].replace("%", "/"),
        "namespace": parts[7].replace("%", "/"),
        "node": parts[8],
        "key": key,
    }
    if tok["kind"] != "NN":
        if len(parts) != 13:
            return None
        tok.update(
            topic=parts[9].replace("%", "/"),
            type=parts[10].replace("%", "/"),
            hash=parts[11].replace("%", "/"),
            qos=parts[12],
        )
    return tok


def gid_of(token_key):
    # rmw_zenoh: XXH3-128 of the token key, low 64 bits then high 64 bits, little-endian.
    return xxhash.xxh3_128_intdigest(token_key.encode()).to_bytes(16, "little")


def check_live(args):
    store = get_typestore(STORES[args.distro])
    wanted = {}
    for t in args.topic:
        name, ros_type = t.split("=")
        wanted[name] = ros_type
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(args.mode))
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    if args.mode == "peer":
        conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    deadline = time.monotonic() + args.timeout

    # Discovery, as rmw_zenoh's graph cache does it at start: a liveliness query.
    pubs, nodes = {}, {}
    while time.monotonic() < deadline and len(pubs) < len(wanted):
        for reply in session.liveliness().get("@ros2_lv/**", timeout=2.0):
            if reply.ok is None:
                continue
            tok = parse_token(str(reply.ok.key_expr))
            if tok is None or tok["domain"] != args.domain:
                continue
            if tok["kind"] == "NN":
                nodes[(tok["zid"], tok["nid"])] = tok
            elif tok["kind"] == "MP" and tok["topic"] in wanted:
                pubs[tok["topic"]] = tok
        if len(pubs) < len(wanted):
            time.sleep(0.2)
    summary = {"topics": {}, "errors": []}
    for name, ros_type in wanted.items():
        tok = pubs.get(name)
        if tok is None:
            summary["errors"].append(f"no publisher token for {name}")
            continue
        h = type_hash(store, args.distro, ros_type)
        if tok["type"] != dds_name(ros_type) or tok["hash"] != h:
            summary["errors"].append(f"{name}: token type/hash {tok['type']} {tok['hash']}")
        if (tok["zid"], tok["nid"]) not in nodes:
            summary["errors"].append(f"{name}: no node token for its publisher")

    lock = threading.Lock()
    done = threading.Event()
    stats = {n: {"valid": 0, "last_seq": 0, "dropped_no_attachment": 0} for n in wanted}
    dqdmp_poses = {}
    samples = {}

    def on_dqdmp(sample):
        try:
            _, _, publish_ns, frame, pose, _ = decode_pose_sample(sample.payload.to_bytes())
        except ValueError:
            return
        if pose is None:
            return
        body = str(sample.key_expr).split("/")[-2]
        s = {"frame": frame, "translation": translation(pose), "rotation": list(pose[:4])}
        with lock:
            dqdmp_poses[(body, publish_ns)] = s

    def on_ros(name, ros_type):
        tok = pubs[name]
        want_gid = gid_of(tok["key"])

        def cb(sample):
            err = None
            st = stats[name]
            if sample.attachment is None:
                # rmw_zenoh drops such samples
                with lock:
                    st["dropped_no_attachment"] += 1
                return
            try:
                seq, ts, gid = zenoh.ext.z_deserialize(
                    tuple[zenoh.ext.Int64, zenoh.ext.Int64, bytes], sample.attachment
                )
            except Exception as e:  # noqa: BLE001
                err = f"{name}: attachment {e}"
            payload = sample.payload.to_bytes()
            msg = None
            if err is None:
                if gid != want_gid:
                    err = f"{name}: GID {gid.hex()} is not XXH3-128 of its token"
                elif payload[:4] != b"\x00\x01\x00\x00":
                    err = f"{name}: encapsulation {payload[:4].hex()}"
                else:
                    msg = store.deserialize_cdr(payload, ros_type)
                    if bytes(store.serialize_cdr(msg, ros_type)) != payload:
                        err = f"{name}: rosbags re-serializes to other bytes"
            with lock:
                if err is None and seq <= st["last_seq"]:
                    err = f"{name}: sequence {seq} after {st['last_seq']}"
                if err is not None:
                    if err not in summary["errors"]:
                        summary["errors"].append(err)
                    return
                st["last_seq"] = seq
                st["valid"] += 1
                st["last_source_timestamp"] = ts
                samples.setdefault(name, []).append(msg)
                if all(s["valid"] >= args.count for s in stats.values()):
                    done.set()

        return cb

    subs = []
    if args.compare_mocap:
        subs.append(session.declare_subscriber(f"{args.compare_mocap}/mocap/*/pose", on_dqdmp))
    for name, ros_type in wanted.items():
        if name not in pubs:
            continue
        key = f"{args.domain}/{name.strip('/')}/{dds_name(ros_type)}/{type_hash(store, args.distro, ros_type)}"
        subs.append(session.declare_subscriber(key, on_ros(name, ros_type)))
    if not summary["errors"]:
        done.wait(max(0.0, deadline - time.monotonic()))
    # Let the dqdmp side of the last samples arrive before comparing.
    time.sleep(0.2)
    with lock:
        for name, ros_type in wanted.items():
            st = stats[name]
            out = dict(st)
            msgs = samples.get(name, [])
            if msgs:
                last = msgs[-1]
                out["frame_id"] = last.header.frame_id
                if ros_type == "sensor_msgs/msg/JointState":
                    out["names"] = list(last.name)
                    out["positions"] = len(last.position)
                    out["velocities"] = len(last.velocity)
                else:
                    o = last.pose.orientation
                    n = math.sqrt(o.x**2 + o.y**2 + o.z**2 + o.w**2)
                    if abs(n - 1.0) > 1e-9:
                        summary["errors"].append(f"{name}: quaternion norm {n}")
                if args.compare_mocap and "/mocap/" in name:
                    body = name.split("/")[-2]
                    matched = 0
                    for m in msgs:
                        stamp = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                        s = dqdmp_poses.get((body, stamp))
                        if s is None:
                            continue
                        p, o = m.pose.position, m.pose.orientation
                        dp = max(abs(a - b) for a, b in zip((p.x, p.y, p.z), s["translation"]))
                        do = max(
                            abs(a - b) for a, b in zip((o.w, o.x, o.y, o.z), s["rotation"])
                        )
                        if dp > 1e-9 or do > 1e-12 or m.header.frame_id != s["frame"]:
                            summary["errors"].append(f"{name}: differs from dqdmp {s}")
                            break
                        matched += 1
                    out["matched_dqdmp"] = matched
                    if matched == 0:
                        summary["errors"].append(f"{name}: no sample matched a dqdmp pose")
            summary["topics"][name] = out
            if st["valid"] < args.count:
                summary["errors"].append(f"{name}: {st['valid']} valid samples of {args.count}")
    for s in subs:
        s.undeclare()
    session.close()
    print(json.dumps(summary))
    return 0 if not summary["errors"] else 1


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--distro", choices=sorted(STORES), default="jazzy")
    sub = ap.add_subparsers(dest="cmd", required=True)
    v = sub.add_parser("vectors", help="compare CDR bytes with rosbags")
    v.add_argument("file")
    live = sub.add_parser("live", help="subscribe like rmw_zenoh")
    live.add_argument("--connect", required=True)
    live.add_argument("--mode", default="peer", choices=["client", "peer"])
    live.add_argument("--domain", type=int, default=0)
    live.add_argument("--topic", action="append", required=True, help="NAME=pkg/msg/Type")
    live.add_argument("--count", type=int, default=10)
    live.add_argument("--timeout", type=float, default=30.0)
    live.add_argument("--compare-mocap", metavar="NAMESPACE", default=None)
    args = ap.parse_args()
    return check_vectors(args) if args.cmd == "vectors" else check_live(args)


if __name__ == "__main__":
    sys.exit(main())
