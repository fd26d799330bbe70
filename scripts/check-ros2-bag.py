#!/usr/bin/env python3
"""Reads an MCAP of the ros2 profile (`recorder convert --to ros2 IN OUT`) with the `rosbags`
library, an implementation independent of the stack's (pip install rosbags): every topic's type
and count, and the first message of each topic deserialised by rosbags' own CDR decoder.

    python3 scripts/check-ros2-bag.py out/run-ros2.mcap
"""
import sys
from pathlib import Path

from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

path = Path(sys.argv[1])
store = get_typestore(Stores.ROS2_JAZZY)
with AnyReader([path], default_typestore=store) as reader:
    first = {}
    counts = {}
    for conn, _t, raw in reader.messages():
        counts[conn.topic] = counts.get(conn.topic, 0) + 1
        if conn.topic not in first:
            first[conn.topic] = (conn.msgtype, reader.deserialize(raw, conn.msgtype))
    for topic in sorted(counts):
        msgtype, msg = first[topic]
        print(f"{topic:32} {msgtype:40} {counts[topic]:6}")
        print(f"    first: {str(msg)[:160]}")
print(f"{sum(counts.values())} messages on {len(counts)} topics read by rosbags")
