#!/usr/bin/env python3
"""Watches `fleet up --ros2` as a ROS 2 tool would, with code independent of the stack's:
Zenoh's Python binding (pip install eclipse-zenoh) and rosbags' CDR decoder and RIHS01
hashes (pip install rosbags). It parses rmw_zenoh's liveliness tokens, checks every sample's
attachment and key (type name and hash), decodes every message, and compares the poses with
the stack's JSON poses on the same network. Exit status 1 on any mismatch.

    fleet up scenarios/paper.toml --ros2 &
    python3 scripts/check-ros2-live.py --seconds 10

--connect defaults to the one-machine rendezvous (tcp/127.0.0.1:7447), --domain to 0 and
--namespace to the stack's default (adrfc).
"""
import argparse
import json
import math
import struct
import sys
import threading
import time

import zenoh
from rosbags.typesys import Stores, get_typestore

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--connect", default="tcp/127.0.0.1:7447")
ap.add_argument("--domain", type=int, default=0)
ap.add_argument("--namespace", default="adrfc")
ap.add_argument("--seconds", type=float, default=10.0)
args = ap.parse_args()

store = get_typestore(Stores.ROS2_JAZZY)
lock = threading.Lock()
samples = []  # (key, payload bytes, attachment bytes or None)
tokens = set()
json_poses = {}  # (robot, stamp ns) -> (x, y, theta)

conf = zenoh.Config()
conf.insert_json5("mode", '"peer"')
conf.insert_json5("connect/endpoints", json.dumps([args.connect]))
conf.insert_json5("scouting/multicast/enabled", "false")
session = zenoh.open(conf)


def on_data(s):
    a = s.attachment
    with lock:
        samples.append((str(s.key_expr), s.payload.to_bytes(), None if a is None else a.to_bytes()))


def on_token(s):
    if s.kind == zenoh.SampleKind.PUT:
        with lock:
            tokens.add(str(s.key_expr))


def on_pose(s):
    p = json.loads(s.payload.to_bytes())
    with lock:
        json_poses[(p["robot"], p["header"]["stamp"])] = (p["x"], p["y"], p["theta"])


subs = [
    session.declare_subscriber(f"{args.domain}/**", on_data),
    session.liveliness().declare_subscriber(f"@ros2_lv/{args.domain}/**", on_token, history=True),
    session.declare_subscriber(f"{args.namespace}/robot/*/pose", on_pose),
]
time.sleep(args.seconds)
with lock:
    samples, tokens, json_poses = list(samples), set(tokens), dict(json_poses)

errors = []
# rmw_zenoh's docs/design.md: @ros2_lv/<domain>/<zid>/<nid>/<eid>/<kind>/<enclave>/<namespace>/
# <node>[/<topic>/<type>/<hash>/<qos>]; `%` stands for `/` inside a chunk.
publishers = {}
nodes = []
for t in sorted(tokens):
    c = t.split("/")
    if c[5] == "NN":
        nodes.append(c)
    elif c[5] == "MP":
        publishers[f"{args.domain}/{c[9].replace('%', '/').lstrip('/')}/{c[10]}/{c[11]}"] = c
print(f"{len(nodes)} node(s): {[n[8] for n in nodes]}; {len(publishers)} publisher tokens")
if len(nodes) != 1:
    errors.append(f"expected one node, got {len(nodes)}")

counts = {}
seqs = {}
matched = 0
for key, payload, att in samples:
    c = key.split("/")
    topic, dds, hash_ = "/" + "/".join(c[1:-2]), c[-2], c[-1]
    pkg, _msg, _dds, name = dds.split("::")
    msgtype = f"{pkg}/msg/{name.rstrip('_')}"
    if key not in publishers:
        errors.append(f"{key}: no publisher token")
    if hash_ != store.hash_rihs01(msgtype):
        errors.append(f"{key}: hash {hash_}, rosbags says {store.hash_rihs01(msgtype)}")
    if att is None or len(att) != 33 or att[16] != 16:
        errors.append(f"{key}: attachment {att!r}")
        continue
    seq, _ts = struct.unpack("<qq", att[:16])
    if key in seqs and seq != seqs[key] + 1:
        errors.append(f"{key}: sequence {seqs[key]} then {seq}")
    seqs[key] = seq
    try:
        msg = store.deserialize_cdr(payload, msgtype)
    except Exception as e:  # noqa: BLE001 (any decoder failure is a finding)
        errors.append(f"{key}: rosbags cannot decode it as {msgtype}: {e}")
        continue
    counts[topic] = counts.get(topic, 0) + 1
    if msgtype == "geometry_msgs/msg/PoseStamped":
        robot = int(topic.split("/")[1].lstrip("abcdefghijklmnopqrstuvwxyz_"))
        ns = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        j = json_poses.get((robot, ns))
        if j is None:
            continue
        th = 2 * math.atan2(msg.pose.orientation.z, msg.pose.orientation.w)
        d = (th - j[2] + math.pi) % (2 * math.pi) - math.pi
        if (msg.pose.position.x, msg.pose.position.y) != (j[0], j[1]) or abs(d) > 1e-9:
            errors.append(f"{topic} at {ns}: {msg.pose} but JSON {j}")
        else:
            matched += 1

for topic in sorted(counts):
    print(f"  {topic:32} {counts[topic]:6}")
print(f"{len(samples)} samples decoded by rosbags; {matched} poses equal to the JSON poses")
if matched == 0:
    errors.append("no PoseStamped matched a JSON pose")
for e in errors[:20]:
    print("MISMATCH:", e)
session.close()
sys.exit(1 if errors else 0)
