"""Benchmark: one full control cycle of the skill controller on the Panda, p50 and p99.

A cycle is what the controller node does per joint state: conditioning on the state
(eq. 7-9), the orientation controller (eq. 10), joint-space composition, inverse
dynamics (Pinocchio RNEA) and the safety layer. At 30 Hz a new drill pose also makes it
fuse the frames again (eq. 6, and the key orientations on SO(3)); the node does that in
the pose callback, so it delays one cycle but is not part of every cycle. Both are
timed, and their sum against the 1 ms period. The loop is closed on Pinocchio's forward
dynamics (not timed). Goal: cycle p99 under 250 us, so that 1 kHz leaves headroom.

Run: ``.venv/bin/python benchmarks/bench_controller.py``
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))

from synthetic import demo_set, drill_pose  # noqa: E402

from kp_promp.model import learn  # noqa: E402
from kp_promp.robot import READY_CONFIGURATION, PandaModel  # noqa: E402
from kp_promp.runtime import single_threaded_blas  # noqa: E402
from kp_promp.skill import SkillController  # noqa: E402

CYCLES = 6000
CAMERA_EVERY = 33  # 30 Hz at 1 kHz


def main() -> None:
    _blas = single_threaded_blas()  # noqa: F841
    model = learn(demo_set(0, 8), 0.15, 2.0)
    robot = PandaModel()
    controller = SkillController(model, robot=robot)
    q, dq, dt = READY_CONFIGURATION.copy(), np.zeros(7), 0.001
    controller.start(q, dq, {"drill": drill_pose(0.5, -0.3, 0.3)})
    cycles, fusions = [], []
    for i in range(CYCLES):
        if i % CAMERA_EVERY == 0:  # the drill drifts and turns slowly, as when it is pushed
            pose = {"drill": drill_pose(0.5 + 1e-5 * i, -0.3, 0.3 + 1e-5 * i)}
            start = time.perf_counter()
            controller.set_frames(pose)
            fusions.append(time.perf_counter() - start)
        start = time.perf_counter()
        result = controller.step(q, dq, dt)
        cycles.append(time.perf_counter() - start)
        ddq = robot.forward_dynamics(q, dq, result.torque)
        dq = dq + ddq * dt
        q = q + dq * dt
    results = {}
    for name, values in (("control cycle", cycles), ("frame fusion (30 Hz)", fusions)):
        us = np.array(values) * 1e6
        results[name] = np.percentile(us, 99)
        print(f"{name:22s}: p50 {np.percentile(us, 50):6.1f} us, p99 {np.percentile(us, 99):6.1f} us, "
              f"max {us.max():7.1f} us ({len(us)} samples)")
    cycle, fusion = results["control cycle"], results["frame fusion (30 Hz)"]
    print(f"control cycle p99 / 250 us goal = {cycle / 250:.2f}; cycle + fusion p99 = {cycle + fusion:.0f} us "
          f"= {(cycle + fusion) / 1000:.2f} of the 1 ms period")


if __name__ == "__main__":
    main()
