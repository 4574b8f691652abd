#!/usr/bin/env python3
"""Print dqdmp mocap poses from any Zenoh network, with nothing but `eclipse-zenoh`.

    python3 -m venv .venv && .venv/bin/pip install eclipse-zenoh==1.10.2
    dqdmp mocap --listen tcp/127.0.0.1:7447 &          # synthetic two-hand motion
    .venv/bin/python examples/python/subscribe_poses.py --connect tcp/127.0.0.1:7447

Subscribes to `<namespace>/mocap/*/pose`, decodes each PoseSample by the byte layout in the
README ("Wire protocol"), checks the encoding and the unit norm, and prints one JSON object per
sample: body, sequence, source time, frame, translation (m), rotation [w, x, y, z], residual.
Exits 0 after --count valid samples, 1 on a timeout or an undecodable sample.
"""

import argparse
import json
import math
import struct
import sys
import threading

import zenoh

ENCODING = "application/postcard;dqdmp/Pose/1"


def varint(b, i):
    """LEB128 unsigned varint at b[i:], as postcard writes integers."""
    value, shift = 0, 0
    while True:
        if i >= len(b) or shift > 63:
            raise ValueError("truncated varint")
        byte = b[i]
        i += 1
        value |= (byte & 0x7F) << shift
        if byte < 0x80:
            return value, i
        shift += 7


def decode_pose_sample(b):
    """PoseSample v1: version u8, sequence varint, source_time f64, publish_time_ns varint,
    frame (varint length + UTF-8), pose Option<[f64; 8]>, residual Option<f64>."""
    if len(b) < 1 or b[0] != 1:
        raise ValueError("not a PoseSample v1")
    i = 1
    seq, i = varint(b, i)
    (source_time,), i = struct.unpack_from("<d", b, i), i + 8
    publish_ns, i = varint(b, i)
    n, i = varint(b, i)
    frame = bytes(b[i:i + n]).decode("utf-8")
    i += n
    pose = None
    tag, i = b[i], i + 1
    if tag == 1:
        pose, i = struct.unpack_from("<8d", b, i), i + 64
    elif tag != 0:
        raise ValueError("bad option tag")
    residual = None
    tag, i = b[i], i + 1
    if tag == 1:
        (residual,), i = struct.unpack_from("<d", b, i), i + 8
    elif tag != 0:
        raise ValueError("bad option tag")
    if i != len(b):
        raise ValueError(f"{len(b) - i} trailing bytes")
    return seq, source_time, publish_ns, frame, pose, residual


def qmul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def translation(pose):
    """t = 2 d r* (the dual part is d = t r / 2)."""
    r, d = pose[:4], pose[4:]
    w, x, y, z = qmul(d, (r[0], -r[1], -r[2], -r[3]))
    return [2 * x, 2 * y, 2 * z]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447")
    ap.add_argument("--namespace", default="dqdmp")
    ap.add_argument("--count", type=int, default=0, help="exit after this many samples (0: never)")
    ap.add_argument("--timeout", type=float, default=30.0, help="seconds to wait for --count")
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
    conf.insert_json5("listen/endpoints", '["tcp/127.0.0.1:0"]')
    conf.insert_json5("scouting/multicast/enabled", "false")

    done = threading.Event()
    state = {"n": 0, "error": None}

    def on_sample(sample):
        key = str(sample.key_expr)
        try:
            if str(sample.encoding) != ENCODING:
                raise ValueError(f"encoding {sample.encoding} is not {ENCODING}")
            seq, t, pub_ns, frame, pose, residual = decode_pose_sample(sample.payload.to_bytes())
            out = {"body": key.split("/")[-2], "sequence": seq, "t": t, "frame": frame,
                   "publish_time_ns": pub_ns, "residual": residual}
            if pose is not None:
                norm = math.sqrt(sum(c * c for c in pose[:4]))
                if abs(norm - 1.0) > 1e-6:
                    raise ValueError(f"rotation norm {norm}")
                out["translation"] = translation(pose)
                out["rotation"] = list(pose[:4])
            else:
                out["gap"] = True
            print(json.dumps(out), flush=True)
            state["n"] += 1
            if args.count and state["n"] >= args.count:
                done.set()
        except Exception as e:  # report and stop: a client that cannot decode is a failure
            state["error"] = f"{key}: {e}"
            done.set()

    with zenoh.open(conf) as session:
        sub = session.declare_subscriber(f"{args.namespace}/mocap/*/pose", on_sample)
        finished = done.wait(args.timeout if args.count else None)
        sub.undeclare()
    if state["error"]:
        print(f"error: {state['error']}", file=sys.stderr)
        return 1
    if args.count and not finished:
        print(f"error: {state['n']} of {args.count} samples within {args.timeout} s", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
