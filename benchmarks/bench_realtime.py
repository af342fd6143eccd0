#!/usr/bin/env python3
"""kp_controller against the sim in realtime mode over DDS: latency and missed periods.

``sim_bridge`` (``mode:=realtime``: 1 kHz joint states on the wall clock, the camera at 30 Hz)
and ``kp_controller`` (the model learned from the bundled example demonstrations) run as
separate processes; this process records every joint state and every command with its arrival
time, and starts the skill again each time it is done (one run lasts about 17 s)
until ``--seconds`` of running have passed; only the time while a run is on counts. For each
command, the latency is measured from the arrival here of the joint state it
answers (the latest one before it) to the arrival of the command: the controller's cycle plus
one DDS hop more than the controller sees, so an upper bound of its own latency. A 1 ms period
without a command counts as missed. Prints p50/p99/p99.9 and the share of missed periods next
to the goals (p99.9 < 1 ms, < 0.1 % missed).

``--background-fusion`` starts the controller with ``background_fusion:=true`` (the fusion after
each camera pose on its worker thread instead of in the pose callback).

Usage: ``.venv/bin/python benchmarks/bench_realtime.py [--seconds 60] [--background-fusion]``
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from ros_domain import claim_domain

LATENCY_GOAL = 1e-3  # s, p99.9
MISSED_GOAL = 1e-3  # share of 1 ms periods


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--background-fusion", action="store_true", help="kp_controller's background_fusion:=true")
    args = parser.parse_args()
    domain = claim_domain()
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray, String
    from std_srvs.srv import Trigger

    from kp_promp.demonstration import example_paths, load_demonstrations
    from kp_promp.model import learn
    from kp_promp.ros.client import RosClient
    from kp_promp.ros.common import LATCHED, RELIABLE

    bin_dir = Path(sys.executable).parent
    processes = [subprocess.Popen([str(bin_dir / name), "--ros-args", *extra], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.STDOUT)
                 for name, extra in (("sim_bridge", ["-p", "mode:=realtime", "-p", "scenario:=demo1"]),
                                     ("kp_controller", ["-p", "payload_mass:=1.0", "-p",
                                                        f"background_fusion:={str(args.background_fusion).lower()}"]))]
    client = RosClient("bench_realtime")
    states, commands, ends = [], [], []
    node = client.node
    node.create_subscription(String, "/kp_controller/events", lambda m: ends.append(time.monotonic())
                             if '"event": "done"' in m.data or '"event": "stopped"' in m.data else None, RELIABLE)
    node.create_subscription(JointState, "/joint_states", lambda m: states.append(time.monotonic()), RELIABLE)
    node.create_subscription(Float64MultiArray, "/effort_controller/commands",
                             lambda m: commands.append(time.monotonic()), RELIABLE)
    model = node.create_publisher(String, "/kp_learner/model", LATCHED)
    model.publish(String(data=learn(load_demonstrations(example_paths()), 0.15, 2.0, frames=["drill"]).to_json()))
    try:
        if not client.spin_until(lambda: len(states) > 100, 60.0):
            raise RuntimeError("no joint states from sim_bridge within 60 s")
        if not client.spin_until(lambda: client.call(Trigger, "/kp_controller/start").success, 60.0):
            raise RuntimeError("kp_controller did not start within 60 s")
        states.clear(), commands.clear()
        runs, deadline = [], time.monotonic() + args.seconds
        while True:
            begin, count = time.monotonic(), len(ends)
            client.spin_until(lambda: len(ends) > count or time.monotonic() > deadline, args.seconds + 60)
            runs.append((begin, ends[-1] if len(ends) > count else time.monotonic()))
            if time.monotonic() > deadline:
                client.call(Trigger, "/kp_controller/stop")
                break
            if not client.spin_until(lambda: client.call(Trigger, "/kp_controller/start").success, 60.0):
                raise RuntimeError("kp_controller did not start again within 60 s")
    finally:
        client.close()
        for process in processes:
            process.send_signal(2)
            process.wait(30)
        domain.close()
    state_times, command_times = np.array(states), np.array(commands)
    running = np.zeros(len(command_times), dtype=bool)
    for begin, end in runs:
        running |= (command_times >= begin) & (command_times <= end)
    command_times = command_times[running]
    answered = np.searchsorted(state_times, command_times) - 1  # the latest state before each command
    valid = answered >= 0
    latency = command_times[valid] - state_times[answered[valid]]
    span = sum(end - begin for begin, end in runs)
    periods = sum(len(np.unique(np.floor((command_times[(command_times >= b) & (command_times <= e)] - b) / 1e-3)))
                  for b, e in runs)
    missed = 1.0 - periods / (span / 1e-3)
    p50, p99, p999 = np.percentile(latency, [50, 99, 99.9])
    print(f"bench_realtime: {len(command_times)} commands in {len(runs)} runs, {span:.1f} s running "
          f"({len(state_times)} joint states)")
    print(f"  state -> command latency p50 {p50 * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us, p99.9 {p999 * 1e6:.0f} us "
          f"({p999 / LATENCY_GOAL:.2f} of the 1 ms goal)")
    print(f"  1 ms periods without a command: {missed * 100:.3f} % ({missed / MISSED_GOAL:.2f} of the 0.1 % goal)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
