"""Peg-in-hole reproduction under shoves: the learned skill from unseen starts, pushed while it runs.

Each trial runs the model learned from the bundled demonstrations (``kp_promp/data/peg_in_hole``)
with the shared :class:`~kp_promp.skill.SkillController` in a :class:`~sim_bridge.peg_in_hole.PegInHoleScene`
lockstep at 1 kHz without ROS, as :mod:`sim_bridge.study.reproduction` runs the drill's models. The
hand is shoved through the sim's hand-wrench input (:meth:`~sim_bridge.sim.PandaScene.set_hand_wrench`,
what ``sim/hand_wrench`` drives): :data:`SHOVES_PER_TRIAL` shoves of 20-40 N for 0.2-0.5 s in random
directions (uniform on the sphere) at random times of the motion, drawn from the trial's seed.

Scores per trial: inserted to full depth at the end (:attr:`PegStatus.inserted`), obstacle contacts
of the peg (and of the arm) over the whole run; and how far the shoves pushed the arm off the learned
distribution: the distance of the TCP from the skill's mean ``Phi(t) mu_w`` (the fused weights
conditioned on the start) in mm and in standard deviations of ``Phi(t) Sigma_w Phi(t)^T``
(Mahalanobis), its largest value from a shove's start to the next shove (or the end), and the time
from the shove's end until the distance is back within :data:`RECOVERY_MARGIN` of what it was when
the shove began (recovered: within the run).

Command line (prints the table of the README)::

    python -m sim_bridge.peg_trials [--trials 10] [--seed 0] [--demos DIR] [--phase-slowing [D0]] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from kp_promp.demonstration import load_demonstrations
from kp_promp.model import KPModel, learn
from kp_promp.skill import ControllerGains, SkillController
from sim_bridge.peg_in_hole import PEG_FRICTION, PEG_MASS, PEG_TEST_SCENARIOS, PegInHoleScene, PegStatus
from sim_bridge.study.scene import panda_model

__all__ = ["A_MAX", "GAINS", "PHASE_SLOWING_DISTANCE", "RECOVERY_MARGIN", "SHOVES_PER_TRIAL", "Shove", "TrialResult",
           "V_MAX", "demo_paths", "draw_shoves", "format_table", "learn_peg_model", "main", "run_trial", "run_trials"]

V_MAX, A_MAX = 0.15, 2.0
#: The study's controller design with the peg's weight carried (the sim does not compensate it).
GAINS = ControllerGains(payload_mass=PEG_MASS)
#: ``d_0`` of the phase slowing (:mod:`kp_promp.phase`) with ``--phase-slowing`` (Mahalanobis distance).
PHASE_SLOWING_DISTANCE = 1.0
SHOVES_PER_TRIAL = 2
FORCE_RANGE = (20.0, 40.0)
DURATION_RANGE = (0.2, 0.5)
#: Recovered: the distance from the mean back within this (m) of its value when the shove began.
RECOVERY_MARGIN = 0.003
#: Sim time (s) the skill holds its last key position before the trial is scored.
HOLD = 1.5
_SAMPLE_EVERY = 10  # control periods between samples of the deviation


def demo_paths(folder: str | Path | None = None) -> list[Path]:
    """The demonstration files of ``folder`` (default: the bundled ``kp_promp/data/peg_in_hole``)."""
    if folder is None:
        folder = Path(__file__).resolve().parents[1] / "kp_promp" / "data" / "peg_in_hole"
    paths = sorted(Path(folder).glob("*.json"))
    if not paths:
        raise ValueError(f"{folder}: no demonstration files (*.json)")
    return paths


def learn_peg_model(folder: str | Path | None = None) -> KPModel:
    """The skill learned from the demonstrations: base frame only, no context, one component."""
    return learn(load_demonstrations(demo_paths(folder)), V_MAX, A_MAX)


@dataclass(frozen=True)
class Shove:
    """A push at the TCP: ``force`` (3,) N in the base's axes from ``start`` for ``duration`` s (sim time)."""

    start: float
    duration: float
    force: NDArray

    def to_dict(self) -> dict:
        return {"start": self.start, "duration": self.duration, "force": self.force.tolist()}


def draw_shoves(rng: np.random.Generator, window: tuple[float, float], count: int = SHOVES_PER_TRIAL
                ) -> tuple[Shove, ...]:
    """``count`` shoves that start in ``window`` (s), in time order and not overlapping."""
    low, high = window
    slots = np.linspace(low, high, count + 1)  # one per slot: they never overlap
    shoves = []
    for k in range(count):
        duration = float(rng.uniform(*DURATION_RANGE))
        start = float(rng.uniform(slots[k], max(slots[k], slots[k + 1] - duration)))
        direction = rng.normal(size=3)
        shoves.append(Shove(start, duration, float(rng.uniform(*FORCE_RANGE)) * direction / np.linalg.norm(direction)))
    return tuple(shoves)


@dataclass
class TrialResult:
    """One reproduction (see the module docstring); lengths in m, times in s."""

    scenario: str
    seed: int
    inserted: bool
    depth: float
    lateral_error: float
    obstacle_contacts: int
    arm_obstacle_contacts: int
    max_deviation: list[float] = field(default_factory=list)  # per shove, m
    max_deviation_sigma: list[float] = field(default_factory=list)  # per shove
    recovery_time: list[float | None] = field(default_factory=list)  # per shove, None: not recovered
    shoves: list[dict] = field(default_factory=list)
    reason: str = ""

    @property
    def success(self) -> bool:
        return self.inserted and self.obstacle_contacts == 0 and not self.reason


def _deviation(model: KPModel, controller: SkillController, position: NDArray) -> tuple[float, float]:
    """Distance (m) of ``position`` from the skill's mean now, and in standard deviations."""
    weights = controller.weights
    phi = model.basis.expand(model.basis.rows_at(min(controller.phase, model.basis.duration)))[0]
    offset = position - phi @ weights.mean
    covariance = phi @ weights.covariance @ phi.T
    return float(np.linalg.norm(offset)), float(np.sqrt(offset @ np.linalg.solve(covariance, offset)))


def run_trial(model: KPModel, scenario: str, seed: int, shoves: Sequence[Shove] | None = None,
              gains: ControllerGains = GAINS, observe: Callable[[PegInHoleScene], None] | None = None,
              peg_friction: float = PEG_FRICTION) -> TrialResult:
    """Run the skill once from ``scenario``'s start; ``shoves`` default to :func:`draw_shoves` of ``seed``.

    The shoves' window is the motion: they start from 0.5 s on and end by the end of the last
    segment (the insertion) at the latest.
    ``observe`` is called with the scene after every step (e.g. to render it); ``peg_friction``
    is the peg's on the block (:class:`~sim_bridge.peg_in_hole.PegInHoleScene`).
    """
    if shoves is None:
        shoves = draw_shoves(np.random.default_rng(seed), (0.5, model.basis.duration))
    scene = PegInHoleScene(scenario, seed=seed, peg_friction=peg_friction)
    controller = SkillController(model, gains, robot=panda_model(), dt=scene.control_period)
    state = scene.state()
    for event in controller.start(state.position[:7], state.velocity[:7], {}):
        scene.gripper(event.action == "close")
    limit = model.basis.duration + 10.0
    samples, reason, done_at, step, active = [], "", None, 0, None
    while scene.time < limit and (done_at is None or scene.time < done_at + HOLD):
        t = scene.time
        active = _apply_shoves(scene, shoves, t, active)
        result = controller.step(state.position[:7], state.velocity[:7], scene.control_period, scene.gripper_width)
        if result.torque is None:
            reason = f"controller refused: {result.reason}"
            break
        if step % _SAMPLE_EVERY == 0:
            samples.append((t, *_deviation(model, controller, result.position)))
        state = scene.step(result.torque)
        step += 1
        if observe is not None:
            observe(scene)
        if result.done and done_at is None:
            done_at = scene.time
    scene.set_hand_wrench(np.zeros(3))
    if not reason and done_at is None:
        reason = f"not done after {limit:.0f} s"
    status: PegStatus = scene.peg_status()
    record = TrialResult(scenario, seed, status.inserted, status.depth, status.lateral_error, status.obstacle_contacts,
                         status.arm_obstacle_contacts, shoves=[s.to_dict() for s in shoves], reason=reason)
    _score_shoves(record, shoves, np.array(samples))
    return record


def _apply_shoves(scene: PegInHoleScene, shoves: Sequence[Shove], t: float, active: Shove | None) -> Shove | None:
    """Start or end the shove due at sim time ``t``; the one acting now."""
    current = next((s for s in shoves if s.start <= t < s.start + s.duration), None)
    if current is not active:
        scene.set_hand_wrench(np.zeros(3) if current is None else current.force)
    return current


def _score_shoves(record: TrialResult, shoves: Sequence[Shove], samples: NDArray) -> None:
    """Per shove: the largest deviation until the next shove, and the time to recover after it."""
    times, metres, sigmas = samples.T
    ends = [s.start for s in shoves[1:]] + [np.inf]
    for shove, until in zip(shoves, ends):
        window = (times >= shove.start) & (times < until)
        record.max_deviation.append(float(metres[window].max()))
        record.max_deviation_sigma.append(float(sigmas[window].max()))
        before = float(metres[np.searchsorted(times, shove.start) - 1]) if times[0] < shove.start else 0.0
        released = shove.start + shove.duration
        back = window & (times >= released) & (metres <= before + RECOVERY_MARGIN)
        record.recovery_time.append(float(times[back][0] - released) if back.any() else None)


def run_trials(model: KPModel, scenarios: Sequence[str] | None = None, seed: int = 0,
               peg_friction: float = PEG_FRICTION, gains: ControllerGains = GAINS) -> list[TrialResult]:
    """One trial per scenario (default: the 10 unseen starts), trial k seeded ``seed + k``."""
    names = [s.name for s in PEG_TEST_SCENARIOS] if scenarios is None else list(scenarios)
    return [run_trial(model, name, seed + k, gains=gains, peg_friction=peg_friction) for k, name in enumerate(names)]


def format_table(results: Sequence[TrialResult]) -> str:
    """A Markdown table of the trials and a summary line."""
    lines = ["| start | shoves (N, s) | inserted | depth mm | obstacle contacts (peg / arm) | max deviation mm (sigma) "
             "| recovery s |", "|---|---|---|---|---|---|---|"]
    for r in results:
        pushes = ", ".join(f"{np.linalg.norm(s['force']):.0f} N {s['duration']:.2f} s @ {s['start']:.1f}"
                           for s in r.shoves)
        deviations = ", ".join(f"{1e3 * m:.0f} ({s:.1f})" for m, s in zip(r.max_deviation, r.max_deviation_sigma))
        recovery = ", ".join("-" if t is None else f"{t:.2f}" for t in r.recovery_time)
        lines.append(f"| {r.scenario} | {pushes} | {'yes' if r.inserted else 'no'}{' ' + r.reason if r.reason else ''} "
                     f"| {1e3 * r.depth:.1f} | {r.obstacle_contacts} / {r.arm_obstacle_contacts} | {deviations} "
                     f"| {recovery} |")
    recovered = sum(t is not None for r in results for t in r.recovery_time)
    shoves = sum(len(r.recovery_time) for r in results)
    deviations = [m for r in results for m in r.max_deviation] or [0.0]
    lines.append("")
    lines.append(f"{sum(r.success for r in results)} of {len(results)} trials inserted to full depth without touching "
                 f"the obstacle; {recovered} of {shoves} shoves recovered from; largest deviation "
                 f"{1e3 * max(deviations):.0f} mm.")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_bridge.peg_trials", description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=len(PEG_TEST_SCENARIOS),
                        help=f"how many of the {len(PEG_TEST_SCENARIOS)} unseen starts to run")
    parser.add_argument("--seed", type=int, default=0, help="seed of trial 1 (trial k: seed + k - 1)")
    parser.add_argument("--demos", type=Path, help="folder of demonstrations (default: the bundled ones)")
    parser.add_argument("--peg-friction", type=float, default=PEG_FRICTION,
                        help=f"sliding friction of the peg on the block (default {PEG_FRICTION}: dry steel)")
    parser.add_argument("--phase-slowing", type=float, nargs="?", const=PHASE_SLOWING_DISTANCE, default=0.0,
                        metavar="D0", help="slow the skill's phase off the distribution (kp_promp.phase) with the "
                                           f"distance scale D0 (default when given: {PHASE_SLOWING_DISTANCE}); "
                                           "without: the phase runs with the clock")
    parser.add_argument("--json", type=Path, help="write the results as JSON here")
    args = parser.parse_args(argv)
    if not 1 <= args.trials <= len(PEG_TEST_SCENARIOS):
        parser.error(f"--trials: expected 1..{len(PEG_TEST_SCENARIOS)}, got {args.trials}")
    if not (args.phase_slowing >= 0.0 and np.isfinite(args.phase_slowing)):
        parser.error(f"--phase-slowing: expected a distance >= 0, got {args.phase_slowing}")
    gains = replace(GAINS, phase_slowing_distance=args.phase_slowing)
    try:
        model = learn_peg_model(args.demos)
    except ValueError as error:
        print(f"peg_trials: error: {error}", file=sys.stderr)
        return 2
    try:
        results = run_trials(model, [s.name for s in PEG_TEST_SCENARIOS[:args.trials]], args.seed, args.peg_friction,
                             gains)
    except ValueError as error:
        print(f"peg_trials: error: {error}", file=sys.stderr)
        return 2
    print(format_table(results))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps([{**asdict(r), "success": r.success} for r in results], indent=2))
    return 0 if all(r.success for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
