"""Benchmark: one full control cycle of the skill controller on the Panda, numpy against compiled, p50 to p99.9.

A cycle is what the controller node does per joint state: conditioning on the state
(eq. 7-9), the orientation controller (eq. 10), joint-space composition, inverse
dynamics (Pinocchio RNEA) and the safety layer. At 30 Hz a new drill pose also makes it
fuse the frames again (eq. 6, and the key orientations on SO(3)). ``numpy`` is the cycle
of ``SkillController(compiled=False)`` (the reference), ``compiled`` that of
``compiled=True`` (the kernels of :mod:`kp_promp.kernels`, what ``kp_controller`` runs).

1. A tight loop (no idle time between cycles), the fixed timing, the fusion inline in
   ``set_frames`` and timed apart: wall and CPU time (``time.thread_time``, which other
   processes on a loaded machine add little to) per cycle, both cycles in turn.
2. The node's situation, paced at 1 kHz (the loop sleeps until the next millisecond, as the
   executor waits for the next joint state), a new drill pose every 33 ms, the drill drifting
   as when it is pushed (the poses are made before the loop: a message's conversion is not
   timed; a loop more than a period late skips the periods gone by, counted as missed, as a
   node answers the newest joint state). The variants run in turn, a fresh run of ``BLOCK`` cycles each, ``--rounds``
   times, so that all of them see the same load:

   - ``numpy, inline``: the pose callback fuses before the next cycle (``set_frames``);
   - ``numpy, background``: ``SkillController(background=True)``: ``set_frames`` only submits
     the pose, a worker thread fuses (with the compiled fusion kernels) and the cycle swaps
     the result in at its start;
   - ``compiled, inline``: ``kp_controller``'s default (``background_fusion`` off): the compiled
     cycle, the numpy fusion in the pose callback;
   - ``compiled, background``, and the same with re-timing on;
   - ``compiled, background, spin``: paced by sleeping until 200 us before the period, then
     spinning (a diagnostic: how much of the cycle's time is the wake-up from sleep);
   - ``compiled, background, SCHED_FIFO``: the loop's thread at SCHED_FIFO 50, as
     ``kp_controller -p realtime_priority:=50`` runs its 1 kHz thread (the worker keeps the normal
     policy); where the system does not permit it, the variant says so and runs under the normal one;
   - ``compiled, background, PM QoS 0``: a CPU latency request of 0 us held during the run
     (``kp_controller -p cpu_dma_latency:=0``): the CPUs poll instead of halting between cycles;
     and ``compiled, background, SCHED_FIFO, PM QoS 0``, both, as a real arm's set-up would run.

   Each cycle is the pose callback (when a pose comes) and ``step``; every cycle is timed,
   including the first cycle that uses a new fusion. Also printed: the latency from the
   period's start to the cycle's end (what a joint state waits: the wake-up, the interpreter
   lock while the worker holds it, and the cycle), and the share of cycles that were
   preempted (involuntary context switches: other processes) or blocked (voluntary ones:
   waiting for the interpreter lock). Goal: every cycle p99 <= 250 us, p99.9 <= 400 us.

The start-up objects are frozen for the garbage collector (``gc.freeze``), as ``kp_controller``
does. The loop is closed on Pinocchio's forward dynamics (not timed). The load average is
printed before and after: compare variants within one run, not across runs.

Run: ``.venv/bin/python benchmarks/bench_controller.py [--rounds 3]``
"""

from __future__ import annotations

import argparse
import gc
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))

from synthetic import demo_set, drill_pose  # noqa: E402

from kp_promp import kernels  # noqa: E402
from kp_promp.model import learn  # noqa: E402
from kp_promp.robot import READY_CONFIGURATION, PandaModel  # noqa: E402
from kp_promp.runtime import realtime_scheduling, request_cpu_latency, single_threaded_blas  # noqa: E402
from kp_promp.skill import SkillController  # noqa: E402

BLOCK = 2000  # cycles of one run of a variant
TIGHT_CYCLES = 3000
CAMERA_EVERY = 33  # 30 Hz at 1 kHz
SPIN = 2e-4  # s before the period that the spinning variant stops sleeping
#: name: (compiled, background, re-timing, spin, SCHED_FIFO priority, PM QoS CPU latency (us, -1: none))
VARIANTS = {"numpy, inline": (False, False, False, False, 0, -1),
            "numpy, background": (False, True, False, False, 0, -1),
            "compiled, inline": (True, False, False, False, 0, -1),
            "compiled, background": (True, True, False, False, 0, -1),
            "compiled, background, re-timing": (True, True, True, False, 0, -1),
            "compiled, background, spin": (True, True, False, True, 0, -1),
            "compiled, background, SCHED_FIFO": (True, True, False, False, 50, -1),
            "compiled, background, PM QoS 0": (True, True, False, False, 0, 0),
            "compiled, background, SCHED_FIFO, PM QoS 0": (True, True, False, False, 50, 0)}
START = {"drill": drill_pose(0.5, -0.3, 0.3)}


def drifting_poses(cycles: int) -> list[dict]:
    """The drill drifts and turns slowly, as when it is pushed (1 cm per second), one pose per camera frame."""
    return [{"drill": drill_pose(0.5 + 1e-5 * i, -0.3, 0.3 + 1e-5 * i)} for i in range(0, cycles, CAMERA_EVERY)]


def tight_loop(model, robot, compiled: bool) -> dict[str, np.ndarray]:
    """Wall and CPU times (us) of the cycles, and the fusions' wall times, of one run without idle time."""
    controller = SkillController(model, robot=robot, compiled=compiled)
    q, dq, dt = READY_CONFIGURATION.copy(), np.zeros(7), 0.001
    controller.start(q, dq, START)
    poses = drifting_poses(TIGHT_CYCLES)
    wall, cpu, fusions = [], [], []
    for i in range(TIGHT_CYCLES):
        if i % CAMERA_EVERY == 0:
            start = time.perf_counter()
            controller.set_frames(poses[i // CAMERA_EVERY])
            fusions.append(time.perf_counter() - start)
        start, start_cpu = time.perf_counter(), time.thread_time()
        result = controller.step(q, dq, dt)
        wall.append(time.perf_counter() - start)
        cpu.append(time.thread_time() - start_cpu)
        ddq = robot.forward_dynamics(q, dq, result.torque)
        dq = dq + ddq * dt
        q = q + dq * dt
    return {name: np.array(values) * 1e6 for name, values in (("wall", wall), ("cpu", cpu), ("fusion", fusions))}


def paced_loop(model, robot, compiled: bool, background: bool, retiming: bool, spin: bool,
               priority: int, cpu_latency: int) -> dict[str, np.ndarray]:
    """One run of ``BLOCK`` cycles at 1 kHz: cycle times and latencies (us), which cycles first used a new
    fusion, were preempted or blocked."""
    controller = SkillController(model, robot=robot, background=background, retiming=retiming, compiled=compiled)
    if (problem := realtime_scheduling(priority)) is not None:  # after the worker started: it keeps the normal policy
        print(f"  (SCHED_FIFO: {problem}; this run is under the normal policy)")
    request, problem = request_cpu_latency(cpu_latency)
    if problem is not None:
        print(f"  ({problem}; this run is without it)")
    q, dq, dt = READY_CONFIGURATION.copy(), np.zeros(7), 0.001
    controller.start(q, dq, START)
    poses = drifting_poses(BLOCK)
    cycles, latency, first_use, preempted, blocked = [], [], [], [], []
    seen, missed = controller.weights, 0
    begin = time.perf_counter()
    for i in range(BLOCK):
        period = begin + (i + missed) * dt
        if (late := int((time.perf_counter() - period) / dt)) > 0:  # periods gone by: answer the newest state
            missed += late
            period += late * dt
        while (wait := period - (SPIN if spin else 0.0) - time.perf_counter()) > 0.0:
            time.sleep(wait)  # idle until the next joint state, as the executor
        while spin and time.perf_counter() < period:
            pass
        before = resource.getrusage(resource.RUSAGE_THREAD)
        start = time.perf_counter()
        if i % CAMERA_EVERY == 0:  # the pose callback, then the cycle it delays
            controller.set_frames(poses[i // CAMERA_EVERY])
        result = controller.step(q, dq, dt)
        end = time.perf_counter()
        after = resource.getrusage(resource.RUSAGE_THREAD)
        cycles.append(end - start)
        latency.append(end - period)
        preempted.append(after.ru_nivcsw > before.ru_nivcsw)
        blocked.append(after.ru_nvcsw > before.ru_nvcsw)
        first_use.append(controller.weights is not seen)
        seen = controller.weights
        ddq = robot.forward_dynamics(q, dq, result.torque)
        dq = dq + ddq * dt
        q = q + dq * dt
    controller.close()
    if request is not None:
        request.close()
    os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return {"cycle": np.array(cycles) * 1e6, "latency": np.array(latency) * 1e6, "first_use": np.array(first_use),
            "preempted": np.array(preempted), "blocked": np.array(blocked), "missed": np.array([missed])}


def percentiles(us: np.ndarray) -> str:
    return (f"p50 {np.percentile(us, 50):6.1f}, p99 {np.percentile(us, 99):6.1f}, "
            f"p99.9 {np.percentile(us, 99.9):6.1f}, max {us.max():7.1f} us")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3, help=f"runs of {BLOCK} cycles per paced variant")
    args = parser.parse_args(argv)
    _blas = single_threaded_blas()  # noqa: F841
    model = learn(demo_set(0, 8), 0.15, 2.0)
    robot = PandaModel()
    if not kernels.warm_up():
        print("numba not available (or KP_PROMP_NUMBA=0): the compiled variants run numpy")
    gc.collect()
    gc.freeze()
    print(f"load average before: {os.getloadavg()[0]:.2f} ({os.cpu_count()} CPUs)")
    print(f"tight loop, {TIGHT_CYCLES} cycles, fusion inline (timed apart):")
    tight = {}
    for compiled in (False, True):
        times = tight["compiled" if compiled else "numpy"] = tight_loop(model, robot, compiled)
        print(f"  {'compiled' if compiled else 'numpy':8s} cycle wall {percentiles(times['wall'])}; "
              f"CPU p50 {np.percentile(times['cpu'], 50):6.1f}, p99 {np.percentile(times['cpu'], 99):6.1f} us")
    ratio = np.median(tight["compiled"]["cpu"]) / np.median(tight["numpy"]["cpu"])
    print(f"  compiled / numpy cycle CPU time: p50 {ratio:.2f}; fusion per pose (inline, numpy): "
          f"{percentiles(tight['numpy']['fusion'])}")
    runs = {name: [] for name in VARIANTS}
    for _ in range(args.rounds):
        for name, setting in VARIANTS.items():
            runs[name].append(paced_loop(model, robot, *setting))
    print(f"paced at 1 kHz, a new drill pose every {CAMERA_EVERY} ms, {args.rounds} x {BLOCK} cycles per variant, "
          f"in turn (load average after: {os.getloadavg()[0]:.2f}):")
    results = {}
    for name in VARIANTS:
        merged = results[name] = {key: np.concatenate([run[key] for run in runs[name]]) for key in runs[name][0]}
        print(f"  {name:42s} every cycle: {percentiles(merged['cycle'])}")
        print(f"  {'':42s} first cycle on a new fusion ({merged['first_use'].sum()}): "
              f"{percentiles(merged['cycle'][merged['first_use']])}")
        print(f"  {'':42s} period start to cycle end: {percentiles(merged['latency'])}; preempted "
              f"{100 * merged['preempted'].mean():.1f} %, blocked {100 * merged['blocked'].mean():.2f} % of cycles; "
              f"{merged['missed'].sum()} periods missed")
    new, old = results["compiled, background"]["cycle"], results["numpy, background"]["cycle"]
    inline = results["numpy, inline"]["cycle"]
    p99, p999 = np.percentile(new, 99), np.percentile(new, 99.9)
    print(f"compiled, background against numpy, background: p50 {np.median(new) / np.median(old):.2f}, "
          f"p99 {p99 / np.percentile(old, 99):.2f}, p99.9 {p999 / np.percentile(old, 99.9):.2f}; against numpy, "
          f"inline: p99 {p99 / np.percentile(inline, 99):.2f}; p99 / 250 us goal = {p99 / 250:.2f}, "
          f"p99.9 / 400 us goal = {p999 / 400:.2f}")
    for name in ("compiled, background, SCHED_FIFO", "compiled, background, PM QoS 0",
                 "compiled, background, SCHED_FIFO, PM QoS 0"):
        cycle = results[name]["cycle"]
        c99, c999 = np.percentile(cycle, 99), np.percentile(cycle, 99.9)
        print(f"{name} against compiled, background: p99 {c99 / p99:.2f}, p99.9 {c999 / p999:.2f}; "
              f"p99 / 250 us goal = {c99 / 250:.2f}, p99.9 / 400 us goal = {c999 / 400:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
