#!/usr/bin/env python3
"""Throughput of the MCAP bag writer (and reader) for JointState-sized messages.

Writes N serialized sensor_msgs/JointState messages (9 joints, as /joint_states of the sim) with
each compression, as the recorder does (CDR bytes in, one chunk of 768 KiB at a time), and reads
them back. Prints messages per second, bytes per message on disk and the compression ratio.

Usage: ``.venv/bin/python benchmarks/bench_mcap.py [--messages N]``
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from pathlib import Path

from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from kp_promp.ros.bag import BagWriter, read_raw

JOINTS = [f"panda_joint{j}" for j in range(1, 8)] + ["panda_finger_joint1", "panda_finger_joint2"]


def joint_states(count: int) -> list[bytes]:
    """Serialized joint states of a smooth motion (realistic entropy for the compressors)."""
    messages = []
    for i in range(count):
        t = i / 1000.0
        msg = JointState(name=JOINTS, position=[math.sin(t + j) for j in range(9)],
                         velocity=[math.cos(t + j) for j in range(9)],
                         effort=[0.1 * math.sin(3 * t + j) for j in range(9)])
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(1_750_000_000_000_000_000 + i * 1_000_000, 10**9)
        messages.append(serialize_message(msg))
    return messages


def bench(directory: Path, messages: list[bytes], compression: str) -> dict[str, float]:
    path = directory / f"bench_{compression}.mcap"
    start = time.perf_counter()
    with BagWriter(path, compression=compression) as bag:
        bag.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        for i, data in enumerate(messages):
            bag.write("/joint_states", data, 1_750_000_000_000_000_000 + i * 1_000_000)
    written = time.perf_counter() - start
    start = time.perf_counter()
    count = sum(1 for _ in read_raw(path))
    read = time.perf_counter() - start
    assert count == len(messages)
    return {"write": len(messages) / written, "read": count / read, "size": path.stat().st_size}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--messages", type=int, default=100_000)
    args = parser.parse_args()
    messages = joint_states(args.messages)
    raw = sum(len(m) for m in messages)
    print(f"{args.messages} JointState messages of {raw / args.messages:.0f} bytes (CDR), {raw / 1e6:.1f} MB")
    with tempfile.TemporaryDirectory() as tmp:
        results = {c: bench(Path(tmp), messages, c) for c in ("none", "lz4", "zstd")}
    base = results["none"]["size"]
    print(f"{'compression':<12}{'write msg/s':>14}{'read msg/s':>14}{'bytes/msg':>11}{'size ratio':>12}"
          f"{'write vs none':>15}")
    for name, r in results.items():
        print(f"{name:<12}{r['write']:>14,.0f}{r['read']:>14,.0f}{r['size'] / args.messages:>11.1f}"
              f"{r['size'] / base:>12.3f}{r['write'] / results['none']['write']:>15.2f}")
    print(f"1 kHz recording needs 1,000 msg/s per topic: zstd headroom x{results['zstd']['write'] / 1000:.0f}")


if __name__ == "__main__":
    main()
