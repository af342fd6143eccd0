"""Benchmark: the CPU time of one control cycle, ``SkillController.step``, against another revision.

The 1 kHz cycle is what every simulated run pays for (the study, the peg and plate trials, the
integration runs): conditioning on the state and the gains of eq. 7-9, the orientation
controller (eq. 10), the joint-space composition, inverse dynamics and the safety layer. Here
it runs closed on Pinocchio's forward dynamics (not timed) for the synthetic pick and place,
from the start through the grasp's dwell, in three settings: the paper's (fixed timing, phase
with the clock), with phase slowing (:mod:`kp_promp.phase`) and with re-timing on and a drill
pushed 4 cm at 1 s (fused and re-timed inline in ``set_frames``, not timed; the cycles then
run on the re-timed plan).

With ``--against REV`` the same loops also run on kp_promp as it is at the git revision
``REV`` (``git archive`` into a temporary directory, first on the path of a subprocess),
alternating with the working tree ``--rounds`` times so that both see the same load; each
prints its per-cycle mean, p50 and p99 and the ratio of the means. The times are the thread's
CPU time (``time.thread_time``), which other processes on a loaded machine add little to
(unlike the wall clock, where being descheduled counts), and of each the lowest of the rounds.
Without ``--against`` only the working tree runs. ``--compiled`` runs the cycle on the compiled
kernels (``SkillController(compiled=True)``, what ``kp_controller`` runs) in every revision that has
them; the others run their numpy cycle.

Run: ``.venv/bin/python benchmarks/bench_step.py [--against main] [--compiled] [--cycles 3000] [--rounds 3]``
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = ("fixed timing", "phase slowing", "re-timing, pushed")
PUSH_CYCLE = 1000


def measure(cycles: int, compiled: bool = False) -> dict[str, list[float]]:
    """CPU times (s, this thread's) of ``cycles`` steps in each setting, with the kp_promp found on the path.

    ``compiled``: ``SkillController(compiled=True)`` where that revision has it (kernels warmed up first).
    """
    sys.path.insert(0, str(ROOT / "test"))
    from synthetic import demo_set, drill_pose

    from kp_promp.model import learn
    from kp_promp.robot import READY_CONFIGURATION, PandaModel
    from kp_promp.runtime import single_threaded_blas
    from kp_promp.skill import ControllerGains, SkillController

    _blas = single_threaded_blas()  # noqa: F841
    model, robot = learn(demo_set(0, 8), 0.15, 2.0), PandaModel()
    options = {"compiled": True} if compiled and "compiled" in inspect.signature(SkillController).parameters else {}
    times = {}
    for name in SETTINGS:
        gains = ControllerGains(phase_slowing_distance=1.0 if name == "phase slowing" else 0.0)
        controller = SkillController(model, gains, robot=robot, retiming=name.startswith("re-timing"), **options)
        q, dq, dt = READY_CONFIGURATION.copy(), np.zeros(7), 0.001
        controller.start(q, dq, {"drill": drill_pose(0.5, -0.3, 0.3)})
        spent = []
        for i in range(cycles):
            if name.startswith("re-timing") and i == PUSH_CYCLE:
                controller.set_frames({"drill": drill_pose(0.54, -0.28, 0.3)})
            start = time.thread_time()
            result = controller.step(q, dq, dt)
            spent.append(time.thread_time() - start)
            ddq = robot.forward_dynamics(q, dq, result.torque)
            dq = dq + ddq * dt
            q = q + dq * dt
        times[name] = spent
    return times


def run_tree(source: Path | None, cycles: int, compiled: bool) -> dict[str, list[float]]:
    """:func:`measure` in a subprocess, on the kp_promp of ``source`` (None: the working tree)."""
    env = dict(os.environ)
    if source is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(source), env.get("PYTHONPATH", "")])
    output = subprocess.run([sys.executable, __file__, "--measure", str(cycles)] + ["--compiled"] * compiled,
                            env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(output.strip().splitlines()[-1])


def export(revision: str, target: Path) -> None:
    """The ``kp_promp`` package of ``revision`` into ``target``."""
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", revision, "kp_promp"], check=True,
                             capture_output=True).stdout
    with tarfile.open(fileobj=BytesIO(archive)) as tar:
        tar.extractall(target, filter="data")


def summary(rounds: list[dict[str, list[float]]], name: str) -> tuple[float, float, float]:
    """Mean, p50 and p99 (us) of one setting: the lowest over the rounds."""
    us = [np.array(r[name]) * 1e6 for r in rounds]
    return (min(float(np.mean(u)) for u in us), min(float(np.percentile(u, 50)) for u in us),
            min(float(np.percentile(u, 99)) for u in us))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", help="git revision to compare with (e.g. main)")
    parser.add_argument("--cycles", type=int, default=3000)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--compiled", action="store_true",
                        help="SkillController(compiled=True) where the revision has it (the working tree)")
    parser.add_argument("--measure", type=int, help=argparse.SUPPRESS)  # the subprocess's part
    args = parser.parse_args(argv)
    if args.measure is not None:
        print(json.dumps(measure(args.measure, args.compiled)))
        return 0
    print(f"load average before: {os.getloadavg()[0]:.2f} ({os.cpu_count()} CPUs); {args.cycles} cycles, "
          f"{args.rounds} rounds")
    with tempfile.TemporaryDirectory() as work:
        old = None
        if args.against:
            old = Path(work)
            export(args.against, old)
        trees = {"working tree": None, **({args.against: old} if old else {})}
        rounds = {label: [] for label in trees}
        for _ in range(args.rounds):
            for label, source in trees.items():
                rounds[label].append(run_tree(source, args.cycles, args.compiled))
    print(f"load average after: {os.getloadavg()[0]:.2f}")
    for name in SETTINGS:
        results = {label: summary(rounds[label], name) for label in trees}
        line = "; ".join(f"{label}: mean {m:6.1f} us, p50 {p50:6.1f} us, p99 {p99:6.1f} us"
                         for label, (m, p50, p99) in results.items())
        if args.against:
            line += f"; speed-up (mean) {results[args.against][0] / results['working tree'][0]:.2f}x"
        print(f"{name:18s} {line}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
