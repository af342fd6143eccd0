#!/usr/bin/env python3
"""The MCAP recorder node over DDS for a minute at the robot's rates.

1 kHz joint states (9 joints) + 1 kHz effort commands (7) + 30 Hz drill poses for ``--seconds``
(60), published on a fixed 1 kHz schedule by this process with ROS default QoS (reliable, keep
last 10) as the nodes do, recorded by ``mcap_recorder`` in another process with its defaults.
Prints what was published and recorded, the ratio (1.0: nothing lost) and how many ticks of
the schedule this process was late for (a loaded machine). ``test/test_mcap_throughput.py`` checks
the same streams for losses without depending on the machine's speed.

Usage: ``.venv/bin/python benchmarks/bench_recorder.py [--seconds S]``
"""

from __future__ import annotations

import argparse
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from ros_domain import claim_domain

POSE_EVERY = 33  # ms: 30 Hz


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    args = parser.parse_args()
    domain = claim_domain()
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from rclpy.duration import Duration
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from kp_promp.ros.bag import bag_summary
    from kp_promp.ros.client import RosClient

    topics = {"/joint_states": JointState, "/effort_controller/commands": Float64MultiArray,
              "/drill/pose": PoseStamped}
    with tempfile.TemporaryDirectory() as directory:
        path = Path(directory) / "run.mcap"
        recorder = subprocess.Popen([str(Path(sys.executable).parent / "mcap_recorder"), "-o", str(path), *topics],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        client = RosClient("bench_recorder")
        publishers = {topic: client.node.create_publisher(kind, topic, 10) for topic, kind in topics.items()}
        if not client.spin_until(lambda: all(p.get_subscription_count() for p in publishers.values()), 30.0):
            raise RuntimeError("mcap_recorder did not subscribe within 30 s")
        state = JointState(name=[f"panda_joint{j}" for j in range(1, 8)], position=[0.0] * 7, velocity=[0.0] * 7)
        command, pose = Float64MultiArray(data=[0.0] * 7), PoseStamped()
        ticks, late, start = int(args.seconds * 1000), 0, time.monotonic()
        for i in range(ticks):
            delay = start + i / 1000 - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                late += 1
            state.position[0] = command.data[0] = float(i)
            publishers["/joint_states"].publish(state)
            publishers["/effort_controller/commands"].publish(command)
            if i % POSE_EVERY == 0:
                publishers["/drill/pose"].publish(pose)
        elapsed = time.monotonic() - start
        for publisher in publishers.values():
            publisher.wait_for_all_acked(Duration(seconds=10))
        recorder.send_signal(signal.SIGINT)
        _, _, usage = os.wait4(recorder.pid, 0)  # the recorder's CPU time: its cost per message
        recorder_cpu = usage.ru_utime + usage.ru_stime
        own = resource.getrusage(resource.RUSAGE_SELF)
        publisher_cpu = own.ru_utime + own.ru_stime
        client.close()
        published = 2 * ticks + len(range(0, ticks, POSE_EVERY))
        counts = bag_summary(path).counts()
        recorded = sum(counts.get(topic, 0) for topic in topics)  # not the derived channels
    rclpy.try_shutdown()
    domain.close()
    print(f"bench_recorder: {published} messages published in {elapsed:.1f} s "
          f"({published / elapsed:.0f} msg/s; {late} of {ticks} ticks late)")
    print(f"  recorded {recorded}: {recorded / published:.6f} of the published, {published - recorded} lost")
    print(f"  recorder CPU {recorder_cpu:.1f} s ({1e6 * recorder_cpu / published:.0f} us per message), "
          f"{recorder_cpu / publisher_cpu:.2f} x this publishing process's")
    return 0 if recorded == published else 1


if __name__ == "__main__":
    sys.exit(main())
