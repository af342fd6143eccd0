#!/usr/bin/env python3
"""kp_controller against the sim in realtime mode over DDS: latency and missed periods.

``sim_bridge`` (``mode:=realtime``: 1 kHz joint states on the wall clock, the camera at 30 Hz)
and ``kp_controller`` (the model learned from the bundled example demonstrations) run as
separate processes; this process starts the skill again each time it is done (one run lasts
about 17 s) until ``--seconds`` of running have passed. It subscribes to no 1 kHz topic: the
sim measures, as a robot's control interface does, and publishes every second on
``sim/control_stats`` per joint state whether a command came before the next state (else the
1 ms period is missed) and the latency from the state's publication to the first command after
it (two DDS hops and the controller's cycle: an upper bound of the controller's latency). Only
the windows that lie wholly inside a run count. Prints p50/p99/p99.9 and the share of missed
periods next to the goals (p99.9 < 1 ms, < 0.1 % missed).

``--background-fusion`` starts the controller with ``background_fusion:=true`` (the fusion after
each camera pose on its worker thread instead of in the pose callback). ``--realtime-priority N``
runs the 1 kHz threads of both processes under SCHED_FIFO N (their ``realtime_priority``);
``--cpu-dma-latency US`` makes both hold a PM QoS request (their ``cpu_dma_latency``: 0 keeps
the CPUs polling instead of halting while they wait); ``--sim-cpus 0 --controller-cpus 1`` pins
each process to its CPUs (their ``cpu_affinity``).

Usage: ``.venv/bin/python benchmarks/bench_realtime.py [--seconds 60] [--background-fusion]
[--realtime-priority N] [--cpu-dma-latency US] [--sim-cpus LIST] [--controller-cpus LIST]``
"""

from __future__ import annotations

import argparse
import json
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
    parser.add_argument("--realtime-priority", type=int, default=0, help="realtime_priority of sim and controller")
    parser.add_argument("--cpu-dma-latency", type=int, default=-1, help="cpu_dma_latency (us) of sim and controller")
    parser.add_argument("--sim-cpus", default="", help="the sim's cpu_affinity, e.g. 0 or 0,1 (default: any CPU)")
    parser.add_argument("--controller-cpus", default="", help="the controller's cpu_affinity (default: any CPU)")
    args = parser.parse_args()
    domain = claim_domain()
    from std_msgs.msg import String
    from std_srvs.srv import Trigger

    from kp_promp.demonstration import example_paths, load_demonstrations
    from kp_promp.model import learn
    from kp_promp.ros.client import RosClient
    from kp_promp.ros.common import LATCHED, RELIABLE

    bin_dir = Path(sys.executable).parent
    realtime = ["-p", f"realtime_priority:={args.realtime_priority}", "-p", f"cpu_dma_latency:={args.cpu_dma_latency}"]
    processes = [subprocess.Popen([str(bin_dir / name), "--ros-args", *extra], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.STDOUT)
                 for name, extra in (("sim_bridge", ["-p", "mode:=realtime", "-p", "scenario:=demo1",
                                                     "-p", "report_period:=1.0", *realtime,
                                                     "-p", f"cpu_affinity:=[{args.sim_cpus}]"]),
                                     ("kp_controller", ["-p", "payload_mass:=1.0", *realtime, "-p",
                                                        f"background_fusion:={str(args.background_fusion).lower()}",
                                                        "-p", f"cpu_affinity:=[{args.controller_cpus}]"]))]
    client = RosClient("bench_realtime")
    windows, ends = [], []
    node = client.node
    node.create_subscription(String, "/kp_controller/events", lambda m: ends.append(time.time())
                             if '"event": "done"' in m.data or '"event": "stopped"' in m.data else None, RELIABLE)
    node.create_subscription(String, "/sim/control_stats", lambda m: windows.append(json.loads(m.data)), RELIABLE)
    model = node.create_publisher(String, "/kp_learner/model", LATCHED)
    model.publish(String(data=learn(load_demonstrations(example_paths()), 0.15, 2.0, frames=["drill"]).to_json()))
    try:
        if not client.spin_until(lambda: windows, 60.0):
            raise RuntimeError("no control stats from sim_bridge within 60 s")
        runs, deadline = [], None
        while True:
            # (the first start of a fresh install compiles the numba kernels before the services exist: ~20 s)
            if not client.spin_until(lambda: client.call(Trigger, "/kp_controller/start", timeout=60.0).success, 60.0):
                raise RuntimeError("kp_controller did not start within 60 s")
            deadline = deadline or time.monotonic() + args.seconds  # --seconds of running, from the first start
            begin, count = time.time(), len(ends)
            client.spin_until(lambda: len(ends) > count or time.monotonic() > deadline, args.seconds + 60)
            runs.append((begin, ends[-1] if len(ends) > count else time.time()))
            if time.monotonic() > deadline:
                client.call(Trigger, "/kp_controller/stop")
                break
        client.spin_until(lambda: windows[-1]["window"][1] > runs[-1][1], 5.0)
    finally:
        client.close()
        for process in processes:
            process.send_signal(2)
            process.wait(30)
        domain.close()
    inside = [w for w in windows if any(b <= w["window"][0] and w["window"][1] <= e for b, e in runs)]
    if not inside:
        raise RuntimeError("no stats window lies inside a run")
    latency = 1e-6 * np.concatenate([w["latency_us"] for w in inside])
    periods = sum(w["periods"] for w in inside)
    missed = sum(w["missed"] for w in inside) / periods
    span = sum(w["window"][1] - w["window"][0] for w in inside)
    p50, p99, p999 = np.percentile(latency, [50, 99, 99.9])
    print(f"bench_realtime: {len(runs)} runs, {len(inside)} windows inside them ({span:.1f} s), {periods} joint "
          f"states, {len(latency)} answered")
    print(f"  state -> command latency p50 {p50 * 1e6:.0f} us, p99 {p99 * 1e6:.0f} us, p99.9 {p999 * 1e6:.0f} us "
          f"({p999 / LATENCY_GOAL:.2f} of the 1 ms goal)")
    print(f"  1 ms periods without a command: {missed * 100:.3f} % ({missed / MISSED_GOAL:.2f} of the 0.1 % goal)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
