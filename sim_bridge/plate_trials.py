"""Plate pushing with a live context: the skill repeats, conditioned on the plate as a camera sees it.

A session runs in a :class:`~sim_bridge.plate_pushing.PlatePushingScene` lockstep at 1 kHz without
ROS, with the model learned from the bundled demonstrations (``kp_promp/data/plate_pushing``, context
= the plate's x, y). The plate is seen as a camera would give it (:class:`PlateCamera`: 30 Hz, 2 mm
noise per axis, 40 ms latency, the defaults of :class:`~sim_bridge.camera.CameraConfig`) and every
measurement is fed to :meth:`~kp_promp.skill.SkillController.set_context` during the motion (eq. 5),
as ``kp_controller`` does with ``/plate/pose``. Repeat mode: when the skill is done it starts again
from where the arm is with the latest measurement as its context.

Meanwhile :data:`DISTURBANCES` scripted disturbances move the plate (:meth:`PlatePushingScene.drag`,
a force of at most 8 N for :data:`DRAG_TIME`), in pairs: a drag, once the plate has rested inside
the radius for :data:`QUIET` s (the skill is then in any phase of a repeat), to a point drawn (seeded)
in the area of the far demonstrations; then a nudge :data:`NUDGE` along x (across the push, which
goes towards +y; alternating sides per pair) :data:`NUDGE_AT` into the push that brings the plate
back (the plate still outside twice the radius), so that the key positions must follow the plate
mid-push. Disturbance ``k``
is recovered when the plate's centre comes to rest (:data:`QUIET` s) within :data:`SUCCESS_RADIUS`
of :data:`~sim_bridge.plate_pushing.CENTRE`, at most :data:`RECOVERY_TIME` after the end of its
drag. Each disturbance has its own recovery window (:class:`Recovery`), from the end of its drag to
that rest or its :data:`RECOVERY_TIME`; a drag's window contains the nudge that interrupts it, so
when the plate rests after the nudge both windows close at that rest, with one final distance (the
plate's), and when it does not they close at their own deadlines.

Re-timing (``--retiming``, issue 16): the controller re-times the rest of the motion whenever a new
context moves a remaining key position (:class:`~kp_promp.skill.RetimingOptions`; ``--retiming-threshold``,
``--retiming-margin``, ``--retiming-max-stretch``, default :data:`PLATE_RETIMING`: the plate's settings),
as ``kp_controller`` does with ``-p retiming:=true``; here synchronously, in ``set_context`` (no worker
thread: a session is lockstep and deterministic). Either way the session reports the peaks of ``|v| / v_max`` and
``|a| / a_max`` per axis along the fused mean trajectory the controller tracks
(:meth:`~kp_promp.skill.SkillController.reference_state` at every cycle of every run), the runs'
durations and the number of re-timings (:class:`Session`).

Command line (prints the table of the README)::

    python -m sim_bridge.plate_trials [--seed 0] [--disturbances 6] [--retiming]
        [--retiming-threshold 1.0] [--retiming-margin 0.03] [--retiming-max-stretch 3]
"""

from __future__ import annotations

import argparse
import sys
from collections import deque
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from numpy.typing import NDArray

from kp_promp.demonstration import load_demonstrations
from kp_promp.model import KPModel, learn
from kp_promp.skill import ControllerGains, RetimingOptions, SkillController
from sim_bridge.camera import CameraConfig
from sim_bridge.plate_pushing import CENTRE, PLATE_COMPONENTS, PlatePushingScene
from sim_bridge.study.scene import panda_model

__all__ = ["DISTURBANCES", "PLATE_RETIMING", "PlateCamera", "Recovery", "SUCCESS_RADIUS", "Session",
           "learn_plate_model", "main", "run", "run_session"]

V_MAX, A_MAX = 0.15, 2.0
DISTURBANCES = 6
SUCCESS_RADIUS = 0.03
#: Where the drags pull the plate to: x range, y range (m), the demonstrations' area.
DRAG_AREA = ((0.50, 0.60), (-0.21, -0.12))
DRAG_TIME = 2.0
#: Sideways displacement (m) a mid-push nudge pulls the plate by, across the push.
NUDGE = 0.04
#: How far into the push segment (fraction of its duration) a nudge begins: the fingers, 3 cm behind the
#: plate at the push's start, have not reached it yet.
NUDGE_AT = 0.05
#: Sim time (s) a drag waits for after the previous disturbance was recovered (the plate at rest).
QUIET = 1.0
#: Longest recovery (s from the end of the drag) that counts, and the window of the last disturbance.
RECOVERY_TIME = 30.0
WINDOW = RECOVERY_TIME + DRAG_TIME
#: Re-timing for the live context (RetimingOptions): the largest threshold (the keys follow the plate the push
#: and the drags move: only a fusion that would break the limits re-times), a margin below the limits so that a
#: noisy frame does not break a re-timed plan again.
PLATE_RETIMING = RetimingOptions(threshold=1.0, margin=0.03)
#: Index of the knot that ends the push (the key position "pushed" of the teaching plan).
PUSHED_KEY = 5


def learn_plate_model(folder: str | Path | None = None) -> KPModel:
    """The skill learned from the demonstrations: base frame, context (plate x, y), one component per
    sector of :data:`~sim_bridge.plate_pushing.DEMO_SECTORS` (:data:`~sim_bridge.plate_pushing.PLATE_COMPONENTS`;
    at most one per demonstration, for a folder of fewer, as the tests' small demos teach)."""
    if folder is None:
        folder = Path(__file__).resolve().parents[1] / "kp_promp" / "data" / "plate_pushing"
    paths = sorted(Path(folder).glob("*.json"))
    if not paths:
        raise ValueError(f"{folder}: no demonstration files (*.json)")
    return learn(load_demonstrations(paths), V_MAX, A_MAX, components=min(PLATE_COMPONENTS, len(paths)))


class PlateCamera:
    """The plate's x, y as a camera gives them: captured at ``config.rate``, Gaussian noise of
    ``config.position_noise`` per axis, delivered ``config.latency`` later (no drop-outs)."""

    def __init__(self, config: CameraConfig, rng: np.random.Generator):
        self.config, self._rng = config, rng
        self._next_capture = 0.0
        self._pending: deque[tuple[float, NDArray]] = deque()

    def update(self, time: float, plate: NDArray) -> list[NDArray]:
        """Capture if due at sim ``time`` (plate (2,) the true x, y); the measurements (2,) delivered now."""
        if time >= self._next_capture:
            self._next_capture += 1.0 / self.config.rate
            noise = self._rng.normal(0.0, self.config.position_noise, 2)
            self._pending.append((time + self.config.latency, plate + noise))
        delivered = []
        while self._pending and self._pending[0][0] <= time:
            delivered.append(self._pending.popleft()[1])
        return delivered


@dataclass(frozen=True)
class Recovery:
    """One disturbance and how the plate ended (m, s).

    ``during`` is what the skill was doing when it began, ``dragged_to`` the drag's target,
    ``displaced`` how far it moved the plate and ``key_shift`` how far the fused key position where the
    push begins (behind the plate) moved meanwhile (x, y): with the context live it follows the plate.
    ``plate_after`` is where the plate was and ``end`` the sim time when the drag ended. Its recovery
    window runs from ``end`` until the plate rests inside the radius or :data:`RECOVERY_TIME` (plus the
    :data:`QUIET` that confirms a rest) has passed: ``final_distance`` is the plate's distance from the
    centre when the window closed, ``recovery_time`` when (after ``end``) the plate last entered the
    radius, if it was inside then, ``runs`` the runs of the skill so far; ``reason`` an error that ended
    the session. A drag's window contains the nudge that follows it: if the plate rests after the nudge
    within both windows, both close at that rest, with the same final distance.
    """

    kind: str
    during: str
    dragged_to: tuple[float, float]
    displaced: float
    key_shift: float
    plate_after: tuple[float, float]
    end: float
    final_distance: float = float("nan")
    recovery_time: float | None = None
    runs: int = 0
    reason: str = ""

    @property
    def deadline(self) -> float:
        """Sim time (s) at which the recovery window closes unless the plate rests inside earlier."""
        return self.end + RECOVERY_TIME + QUIET

    @property
    def recovered(self) -> bool:
        return (not self.reason and self.final_distance <= SUCCESS_RADIUS and self.recovery_time is not None
                and self.recovery_time <= RECOVERY_TIME)


class _Session:
    """The repeated skill, the camera and the disturbance script in one scene (see the module docstring)."""

    def __init__(self, model: KPModel, seed: int, observe: Callable[[PlatePushingScene], None] | None,
                 retiming: bool | RetimingOptions = False):
        self.rng = np.random.default_rng(seed)
        self.scene = PlatePushingScene("plate2", seed=seed)
        self.scene.set_plate(CENTRE)
        self.observe = observe
        self.camera = PlateCamera(CameraConfig(), np.random.default_rng(seed + 1000))
        self.controller = SkillController(model, ControllerGains(), robot=panda_model(),
                                          dt=self.scene.control_period, retiming=retiming)
        self.peaks = np.zeros((2, 3))  # largest |v|, |a| (x, y, z) of the tracked mean so far
        self.durations: list[float] = []  # of the finished runs (their last plan)
        self.retimings = 0  # re-timings switched to
        # largest one-cycle change of the reference's position, velocity, acceleration (norms; within a run):
        # [0] on the cycles that switch to a re-timed plan, [1] on every other cycle (new fusions included)
        self.changes = np.zeros((2, 3))
        self.reference: NDArray | None = None  # the last cycle's reference state (3, 3), None at a start
        self.seen: NDArray | None = None
        self.running, self.runs = False, 0
        self.state = self.scene.state()

    def segment(self) -> str:
        """What the skill is doing now: approach, push or retract (idle before the first run)."""
        if not self.running:
            return "idle"
        keys = self.controller.plan.key_times
        if self.controller.phase < keys[PUSHED_KEY - 1]:
            return "approach"
        return "push" if self.controller.phase < keys[PUSHED_KEY] else "retract"

    def push_fraction(self) -> float:
        """How far into the push segment the phase is (0..1; outside it, clipped)."""
        keys = self.controller.plan.key_times
        begin, end = keys[PUSHED_KEY - 1], keys[PUSHED_KEY]
        return float(np.clip((self.controller.phase - begin) / (end - begin), 0.0, 1.0))

    def step(self) -> str:
        """One cycle: camera, context, (re)start, control, physics; an error message or ''."""
        scene, controller = self.scene, self.controller
        for measurement in self.camera.update(scene.time, scene.plate_position()):
            self.seen = measurement
            if self.running:
                controller.set_context(measurement)
        if self.seen is not None and (not self.running or controller.done):
            if self.running:
                self.durations.append(controller.plan.duration)
            for event in controller.start(self.state.position[:7], self.state.velocity[:7], {}, context=self.seen):
                scene.gripper(event.action == "close")
            self.running, self.runs, self.reference = True, self.runs + 1, None
        torque = None
        if self.running:
            result = controller.step(self.state.position[:7], self.state.velocity[:7], scene.control_period,
                                     scene.gripper_width)
            if result.torque is None:
                return f"controller refused: {result.reason}"
            torque = result.torque
            self._track(controller.reference_state(), result.retimed)
        self.state = scene.step(torque)
        if self.observe is not None:
            self.observe(scene)
        return ""

    def _track(self, reference: NDArray, retimed: bool) -> None:
        """The peaks and the one-cycle changes of the reference ``reference`` (3, 3: position, velocity,
        acceleration) on this cycle, which switched to a re-timed plan if ``retimed``."""
        self.peaks = np.maximum(self.peaks, np.abs(reference[1:]))
        self.retimings += retimed
        if self.reference is not None:
            row = 0 if retimed else 1
            self.changes[row] = np.maximum(self.changes[row], np.linalg.norm(reference - self.reference, axis=1))
        self.reference = reference

    def push_start(self) -> NDArray:
        """The fused key position where the push begins (x, y) (2,)."""
        keys = self.controller.weights.mean[:3 * self.controller.model.n_key_positions].reshape(-1, 3)
        return keys[PUSHED_KEY - 1, :2].copy()

    def distance(self) -> float:
        return float(np.linalg.norm(self.scene.plate_position() - CENTRE))


def _window(session: _Session, until: Callable[[], bool], limit: float,
            entered: float | None = None) -> tuple[float | None, str]:
    """Run until ``until()`` or sim time ``limit``; (time the plate last entered the radius, error).

    ``entered`` is when it last entered before (None: outside), for a window that continues another.
    """
    while session.scene.time < limit and not until():
        reason = session.step()
        if reason:
            return entered, reason
        inside = session.distance() <= SUCCESS_RADIUS
        entered = (entered if entered is not None else session.scene.time) if inside else None
    return entered, ""


def _resting_inside(session: _Session) -> Callable[[], bool]:
    """Whether the plate has been inside the radius for :data:`QUIET` s (a disturbance recovered)."""
    quiet_since = [session.scene.time]

    def resting() -> bool:
        if session.distance() > SUCCESS_RADIUS:
            quiet_since[0] = session.scene.time
        return session.scene.time - quiet_since[0] >= QUIET
    return resting


def _pushing_back(session: _Session) -> bool:
    """Whether the skill is :data:`NUDGE_AT` into a push with the plate still outside twice the radius."""
    return (session.segment() == "push" and session.push_fraction() >= NUDGE_AT
            and session.distance() > 2 * SUCCESS_RADIUS)


def _disturb(session: _Session, kind: str, target: NDArray) -> Recovery:
    """Drag the plate towards ``target`` for :data:`DRAG_TIME`; the disturbance, its window still open."""
    scene = session.scene
    during, before, key_before = session.segment(), scene.plate_position(), session.push_start()
    end = scene.time + DRAG_TIME
    scene.drag(target, end)
    _, reason = _window(session, lambda: False, end)
    after = scene.plate_position()
    return Recovery(kind, during, (float(target[0]), float(target[1])), float(np.linalg.norm(after - before)),
                    float(np.linalg.norm(session.push_start() - key_before)), (float(after[0]), float(after[1])),
                    end, reason=reason)


def _recover(session: _Session, pending: Sequence[Recovery]) -> list[Recovery]:
    """Run the recovery windows of ``pending`` (in the order of their ends) and close each with its outcome."""
    resting = _resting_inside(session)
    entered, reason = None, next((d.reason for d in pending if d.reason), "")
    closed = []
    for d in pending:
        if not reason and not resting():
            entered, reason = _window(session, resting, d.deadline, entered)
        closed.append(replace(d, final_distance=session.distance(), runs=session.runs, reason=reason,
                              recovery_time=None if entered is None else max(entered - d.end, 0.0)))
    return closed


@dataclass(frozen=True)
class Session:
    """What a session gave: the recoveries, and along the tracked mean of all its runs the peaks of
    ``|v| / v_max`` and ``|a| / a_max`` (3,) per axis; the durations (s) of its finished runs (their
    last plan: re-timed, if it was), the re-timings switched to in all runs, the sim time (s), and
    ``changes`` (2, 3): the largest one-cycle change (norm) of the reference's position, velocity and
    acceleration on the cycles that switched to a re-timed plan ([0]) and on all others ([1])."""

    recoveries: list[Recovery]
    velocity_peak: NDArray
    acceleration_peak: NDArray
    durations: list[float]
    retimings: int
    time: float
    changes: NDArray


def run_session(model: KPModel, seed: int = 0, disturbances: int = DISTURBANCES,
                observe: Callable[[PlatePushingScene], None] | None = None,
                retiming: bool | RetimingOptions = False) -> list[Recovery]:
    """One session of ``disturbances`` disturbances (see the module docstring); one :class:`Recovery` each.

    ``observe`` is called with the scene after every step (e.g. to render it); ``retiming`` turns on the
    controller's online re-timing (True: the default :class:`~kp_promp.skill.RetimingOptions`).
    """
    return run(model, seed, disturbances, observe, retiming).recoveries


def run(model: KPModel, seed: int = 0, disturbances: int = DISTURBANCES,
        observe: Callable[[PlatePushingScene], None] | None = None,
        retiming: bool | RetimingOptions = False) -> Session:
    """:func:`run_session` with the limits and timing of the runs (:class:`Session`)."""
    session = _Session(model, seed, observe, retiming)
    scene = session.scene
    _window(session, lambda: session.running, 1.0)  # the first measurement starts the skill
    recoveries: list[Recovery] = []
    while len(recoveries) < disturbances:
        _window(session, _resting_inside(session), scene.time + WINDOW)
        pending = [_disturb(session, "drag", np.array([session.rng.uniform(*axis) for axis in DRAG_AREA]))]
        if len(recoveries) + 1 < disturbances and not pending[0].reason:
            _, reason = _window(session, lambda: _pushing_back(session), pending[0].deadline)
            if not reason and _pushing_back(session):  # else the drag's window closed before any push back
                side = 1.0 if len(recoveries) % 4 == 0 else -1.0
                pending.append(_disturb(session, "nudge", scene.plate_position() + [side * NUDGE, 0.0]))
            pending[0] = replace(pending[0], reason=reason)
        recoveries.extend(_recover(session, pending))
        if recoveries[-1].reason:
            break
    return Session(recoveries, session.peaks[0] / model.v_max, session.peaks[1] / model.a_max, session.durations,
                   session.retimings, scene.time, session.changes.copy())


def format_limits(result: Session) -> str:
    """The peaks against the limits and the runs' timing, one line."""
    durations = np.array(result.durations) if result.durations else np.full(1, np.nan)
    return (f"peaks along the tracked mean: |v|/v_max {' '.join(f'{v:.2f}' for v in result.velocity_peak)}, "
            f"|a|/a_max {' '.join(f'{a:.2f}' for a in result.acceleration_peak)} (x y z); "
            f"{len(result.durations)} finished runs of {durations.mean():.2f} s "
            f"({durations.min():.2f}-{durations.max():.2f}), {result.retimings} re-timings; "
            f"session {result.time:.1f} s\n"
            f"largest one-cycle change of the reference (p mm, v mm/s, a mm/s^2): at the switches "
            f"{' '.join(f'{1e3 * c:.3g}' for c in result.changes[0])}, at every other cycle "
            f"{' '.join(f'{1e3 * c:.3g}' for c in result.changes[1])}")


def format_table(recoveries: Sequence[Recovery]) -> str:
    lines = ["| # | disturbance | skill was | plate moved mm | push-start key moved mm | plate after it (x, y) m "
             "| final distance mm | recovered after s | recovered |", "|---|---|---|---|---|---|---|---|---|"]
    for k, r in enumerate(recoveries):
        time = "-" if r.recovery_time is None else f"{r.recovery_time:.1f}"
        lines.append(f"| {k + 1} | {r.kind} | {r.during} | {1e3 * r.displaced:.0f} | {1e3 * r.key_shift:.0f} | "
                     f"{r.plate_after[0]:.3f}, {r.plate_after[1]:.3f} | "
                     f"{1e3 * r.final_distance:.0f} | {time} | {'yes' if r.recovered else 'no ' + r.reason} |")
    lines += ["", f"{sum(r.recovered for r in recoveries)} of {len(recoveries)} disturbances recovered "
              f"(plate within {1e3 * SUCCESS_RADIUS:.0f} mm of the centre, within {RECOVERY_TIME:.0f} s of the "
              f"drag's end); {recoveries[-1].runs if recoveries else 0} runs of the skill."]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_bridge.plate_trials", description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--disturbances", type=int, default=DISTURBANCES)
    parser.add_argument("--retiming", action="store_true", help="re-time the rest of a run on every moved context")
    parser.add_argument("--retiming-threshold", type=float, default=PLATE_RETIMING.threshold,
                        help="m (RetimingOptions)")
    parser.add_argument("--retiming-margin", type=float, default=PLATE_RETIMING.margin, help="fraction of the limits")
    parser.add_argument("--retiming-max-stretch", type=float, default=PLATE_RETIMING.max_stretch,
                        help="longest re-timed rest, times the offline rest")
    args = parser.parse_args(argv)
    if args.disturbances < 1 or args.seed < 0:
        parser.error("--disturbances must be positive and --seed non-negative")
    try:
        options = RetimingOptions(args.retiming, args.retiming_threshold, margin=args.retiming_margin,
                                  max_stretch=args.retiming_max_stretch)
    except ValueError as error:
        parser.error(str(error))
    result = run(learn_plate_model(), args.seed, args.disturbances, retiming=options)
    print(format_table(result.recoveries))
    print(format_limits(result))
    return 0 if all(r.recovered for r in result.recoveries) else 1


if __name__ == "__main__":
    sys.exit(main())
