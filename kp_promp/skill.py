"""Running a learned skill on the Panda: phase, frames, orientation, joint-space composition.

:class:`SkillController` is the whole control phase of the paper (section IV) without
ROS. Each cycle it

1. advances the phase with the clock, resting at the knots where the gripper acts (it
   reports the action and waits ``gripper_dwell``) and holding the last key position at
   the end;
2. when the object moved, fuses the weight distributions of the frames for the new
   poses (eq. 6) and the key orientations (section IV-B), once per new pose;
3. runs the probabilistic adaptive controller on the end-effector position (eq. 7-9,
   :mod:`kp_promp.controller`) and the orientation controller (eq. 10) towards the key
   orientation interpolated along the segment;
4. composes the position, orientation and posture tasks in joint space as a product of
   Gaussians, i.e. weighted least squares on the joint accelerations, bounds them for
   the joint position and velocity limits (:mod:`kp_promp.safety`);
5. turns them into torques by inverse dynamics (Pinocchio RNEA, gravity excluded as the
   Panda compensates it itself; the held payload's weight is added when it is known),
   then saturates and rate-limits them. Any non-finite input gives no command at all.
   Part of the joints' Coulomb friction is fed forward (the model's rotor inertia is in
   Pinocchio's model).

The skill starts from where the robot is: at ``start`` the weight distribution is
conditioned on the measured start position and velocity (the first key position and
the start velocity of ``w``), and that observation is kept when the frames move.

Frozen object poses after a grasp: from the first close action of a run on, until the next
``start``, new object poses (and contexts) are not fused. While held, the object moves with
the hand; after the release it lies where it was put, and since the component was chosen
from the start state (section III-B), fusing its new pose would move the key positions
of its frame still ahead (a 5 cm step of the handover's reference right after the
release). The fusion in force at the grasp is kept.

Task context and component (section III-B, eq. 5): ``start`` takes the context ``s`` and
:meth:`SkillController.set_context` a new one mid-motion; a new context is fused exactly as
a new object pose (the same :meth:`SkillController.replan`, in the call or on the worker),
as both are conditioning inputs. The mixture component that runs is chosen at ``start``
from its responsibilities for the measured start position and the context, and chosen
again at every new context, for the end effector's position measured at the latest cycle
where each component's trajectory (conditioned on the new context) is at the current phase
(:meth:`~kp_promp.frames.FramedMixture.component_weights_at`; at phase 0 the same as at the
start), with the hysteresis of :class:`kp_promp.frames.ComponentActivation`: it never flips
back and forth within one run. Given the start position alone, a plate pushed past the
centre mid-push handed the push to another sector's component, whose keys were 30 cm away.

Online re-timing (an extension, :mod:`kp_promp.retiming`): when a new fusion moves a
remaining key position by more than ``RetimingOptions.threshold`` from those the current
timing was computed for, the rest of the motion is re-timed (eq. 3 from the current
reference state on) and the skill switches to it at the switch time ``t_s`` with the
reference's position, velocity and acceleration continuous: at ``t_s`` the new link
starts exactly from the state of the reference being tracked (the plan and fusion in force
before the switch). Later fusions move every link of the plan as they move the offline
trajectory. ``retiming=False`` keeps the offline timing always; without moves above the
threshold the offline timing is kept anyway. A live context the skill itself moves (the plate
the push moves, seen by a noisy camera) needs a threshold above the noise and a ``margin``
below the limits for the re-timed rest, and ``max_stretch`` bounds how much longer than the
offline rest a re-timing may make it (:class:`RetimingOptions`).

Double-buffered hand-over: every new fusion (and re-timing) is one immutable
:class:`PlanUpdate`, built completely and then published by a single reference
assignment; each cycle picks up the latest published one at its start and uses nothing
else. With ``background=True`` :meth:`SkillController.set_frames` only submits the poses
to a worker thread (:class:`kp_promp.worker.LatestRequestWorker`: the latest request wins,
a running computation is superseded, never queued) and the cycle after the result is
published uses it. Without it (the default, deterministic for tests and replays) the
update is computed in ``set_frames`` itself. :meth:`SkillController.hand_over` takes an
update computed elsewhere (:meth:`SkillController.replan`).

Compiled cycle: with ``compiled=True`` steps 3-4 (eq. 7-10 and the composition with its bounds) run
in one call of :func:`kp_promp.kernels.cycle_accelerations`, the numpy code here and in
:mod:`kp_promp.controller` staying the reference (the same to rounding); ``kp_controller`` runs it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Mapping, Protocol, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kp_promp import kernels
from kp_promp import quaternion as quat
from kp_promp.basis import OptimalBasis
from kp_promp.controller import TrajectoryTracker
from kp_promp.distribution import Gaussian
from kp_promp.frames import ComponentActivation, FramedMixture
from kp_promp.linalg import solve_spd
from kp_promp.orientation import OrientationGaussian, angular_velocity_command
from kp_promp.phase import PhaseRate, mahalanobis, scale_rows
from kp_promp.retiming import Plan, RestTiming, retimed_plan
from kp_promp.robot import JOINT_FRICTION, PandaLimits, PandaModel, READY_CONFIGURATION
from kp_promp.safety import JOINT_BOUND_PARAMETERS, TorqueGuard, joint_acceleration_bounds
from kp_promp.transforms import Pose
from kp_promp.validation import finite_array
from kp_promp.worker import LatestRequestWorker

__all__ = ["ControllerGains", "GripperEvent", "PlanUpdate", "RetimingOptions", "SkillBasis", "SkillController",
           "SkillModel", "StepResult"]

GRAVITY = 9.81
#: Finger opening (m) below which a closed gripper holds nothing.
EMPTY_GRIPPER_WIDTH = 0.005


class SkillBasis(Protocol):
    """What the controller needs of a basis: :class:`kp_promp.basis.OptimalBasis` has it.

    ``knots`` (K,) are the times of the skill's events (the key positions), ``durations``
    their differences and ``duration`` the total; ``find_segment(t)`` the segment ``t`` is
    in and the time into it (:class:`kp_promp.basis.KnotBasis` provides these);
    ``rows_at(t)`` gives the position, velocity and acceleration rows (3, B) of one DoF
    and ``expand`` makes them 3-D.
    """

    n_dof: int
    knots: NDArray
    durations: NDArray

    @property
    def duration(self) -> float: ...

    def find_segment(self, t: float) -> tuple[int, float]: ...

    def rows_at(self, t: float) -> NDArray: ...

    def expand(self, rows: NDArray) -> NDArray: ...


class SkillModel(Protocol):
    """What the controller needs of a skill: :class:`kp_promp.model.KPModel` has it.

    ``gripper`` is the state to be in at each knot, ``timing.rest_knots`` the knots where
    the trajectory stops; the weight distribution (over the basis weights, base frame) and
    the orientation Gaussians (one per knot) are fused for the given frame poses.
    """

    basis: SkillBasis
    gripper: tuple[str, ...]
    timing: object
    n_key_positions: int
    context_dim: int

    def component_weights(self, context=None, start=None) -> NDArray: ...

    def component_weights_at(self, context, position, t: float) -> NDArray: ...

    def weight_distribution(self, poses: Mapping[str, Pose], context=None, component=None) -> Gaussian: ...

    def key_orientations(self, poses: Mapping[str, Pose], context=None, component=None,
                         initial: Sequence[OrientationGaussian] = ()) -> tuple[OrientationGaussian, ...]: ...


@dataclass(frozen=True)
class ControllerGains:
    """Design parameters of the control phase (defaults tuned for the Panda at 1 kHz).

    Position (eq. 7-9): ``stiffness`` K (1/s^2) and ``damping`` D (1/s, default
    critical ``2 sqrt(K)``), expected tracking errors ``tracking_std`` (m) and
    ``velocity_tracking_std`` (m/s). Orientation (eq. 10): ``orientation_gain`` K_ori
    (1/s), ``orientation_damping`` D_ori (1/s), control error ``orientation_error_std``
    (rad), ``max_angular_velocity`` (rad/s) for the clipping. Composition: the standard
    deviations of the three tasks' accelerations (m/s^2, rad/s^2) set their weights in
    the product of Gaussians; the posture task pulls weakly towards ``posture``. Friction:
    ``friction_compensation`` of the nominal Coulomb friction
    (:data:`kp_promp.robot.JOINT_FRICTION`) is fed forward in the direction of the commanded
    joint velocity, smoothed over ``friction_velocity`` (rad/s); less than all of it, as an
    overcompensated joint chatters. Phase slowing (an extension, :mod:`kp_promp.phase`, off
    by default): with ``phase_slowing_distance`` ``d_0`` > 0 the phase advances at the rate
    ``1 / (1 + (d / d_0)^2)`` of the Mahalanobis distance ``d`` of the TCP from the reference's
    distribution, low-passed with ``phase_rate_time_constant`` (s); 0: the phase runs with the
    clock, as in the paper.
    """

    stiffness: float = 400.0
    damping: float | None = None
    tracking_std: float = 0.01
    velocity_tracking_std: float = 0.02
    orientation_gain: float = 4.0
    orientation_damping: float = 40.0
    orientation_error_std: float = float(np.deg2rad(10.0))
    max_angular_velocity: float = 1.0
    posture_stiffness: float = 25.0
    position_task_std: float = 0.1
    orientation_task_std: float = 0.3
    posture_task_std: float = 30.0
    posture: tuple[float, ...] = tuple(READY_CONFIGURATION)
    gripper_dwell: float = 1.0
    payload_mass: float = 0.0
    start_std: float = 1e-4
    friction_compensation: float = 0.8
    friction_velocity: float = 0.01
    phase_slowing_distance: float = 0.0
    phase_rate_time_constant: float = 0.1

    @property
    def position_damping(self) -> float:
        return 2.0 * np.sqrt(self.stiffness) if self.damping is None else self.damping


@dataclass(frozen=True)
class RetimingOptions:
    """Online re-timing (see the module docstring): when it is due and what it may do.

    A re-timing is due when a new fusion breaks the limits on the current timing (exact
    extrema) by more than ``limit_tolerance`` (relative), or moves a remaining fused key
    position more than ``threshold`` (m, on some axis) from those the timing was computed
    for. ``lead`` (s of phase): with a background worker the switch is this far ahead of the
    phase at the request (or twice the last re-timing's wall time, if longer), so that the
    result is ready before it (a result that comes too late is used without its new timing,
    and the next pose asks again). ``enabled=False`` keeps the offline timing.

    A context the skill itself moves (plate pushing: the keys follow the plate, seen by a
    camera with noise, that the push moves) needs two more settings, so that re-timing does
    not fight it: ``threshold`` large against what the noise and the push move the keys by (1 m,
    the largest: only the limit trigger re-times, which is not affected), and ``margin``: the re-timed
    rest is computed for the limits times ``1 - margin``, so that a re-timed plan, which rides
    its limits, is not broken again by the next noisy pose (without it every camera frame
    re-timed the plate's run); the time cost is about ``margin`` of the rest. ``max_stretch``:
    a re-timing whose rest (from the switch) would be longer than ``max_stretch`` times the
    offline timing's rest from the same point of the motion (key segment and fraction along
    it) is not switched to: the current timing is kept (the phase rate and the joint limit
    guard take over). This bounds how far repeated re-timings from the current state may
    lengthen the run (a rest-to-rest approach re-timed from every noisy pose near its end
    only grew longer: a 1.5 s segment became 11 s). The defaults (5 mm, 0.1 %, no margin,
    3x) keep the drill handover as it was; the plate pushing needs 1 m and 3 % (with 3 cm the
    keys, which follow a plate dragged 10-30 cm, re-timed the three-sector plate model's runs 343
    times in a session and made them 25 % longer; with 1 m, 2-11 times). Out of range
    (negative, NaN, ``margin`` not below 1, ``max_stretch`` below 1): ValueError.
    """

    enabled: bool = True
    threshold: float = 0.005
    limit_tolerance: float = 1e-3
    lead: float = 0.05
    margin: float = 0.0
    max_stretch: float = 3.0

    def __post_init__(self):
        checks = {"threshold": self.threshold >= 0.0, "limit_tolerance": self.limit_tolerance >= 0.0,
                  "lead": self.lead >= 0.0, "margin": 0.0 <= self.margin < 1.0, "max_stretch": self.max_stretch >= 1.0}
        bad = [name for name, good in checks.items() if not (good and math.isfinite(getattr(self, name)))]
        if bad:
            raise ValueError(f"RetimingOptions: out of range: {', '.join(bad)} (threshold, limit_tolerance, lead >= 0, "
                             f"0 <= margin < 1, max_stretch >= 1)")


@dataclass(frozen=True)
class PlanUpdate:
    """What a cycle runs on, swapped in whole at a cycle boundary (see the module docstring).

    ``weights`` is the fused weight Gaussian (the model's ``w``, conditioned on the start),
    ``link_weights`` the same per link of ``plan``; ``switch`` is the re-timing's switch
    time (None: no new timing) and ``fallback`` the same fusion on the previous plan, used
    when the switch has already passed; ``retiming`` the re-timing's result, if any.
    """

    weights: Gaussian
    orientations: tuple[OrientationGaussian, ...]
    rotvecs: NDArray
    plan: Plan
    link_weights: tuple[Gaussian, ...]
    switch: float | None = None
    fallback: PlanUpdate | None = None
    retiming: RestTiming | None = None


@dataclass(frozen=True)
class GripperEvent:
    """The gripper must ``action`` ("close" or "open") on reaching key position ``key``."""

    key: int
    action: str


@dataclass(frozen=True)
class StepResult:
    """What one control cycle decided (``torque`` is None when nothing may be sent).

    ``retimed`` is True on the cycle that first runs on a re-timed plan (``retimings`` counts them).
    """

    torque: NDArray | None
    reason: str | None
    phase: float
    events: tuple[GripperEvent, ...] = ()
    position: NDArray = field(default_factory=lambda: np.full(3, np.nan))
    reference_position: NDArray = field(default_factory=lambda: np.full(3, np.nan))
    planned_position: NDArray = field(default_factory=lambda: np.full(3, np.nan))
    reference_orientation: NDArray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    done: bool = False
    retimed: bool = False  # this cycle is the first on a new timing (a re-timing switched to)


def _peak_ratio(plan: Plan, link_weights: Sequence[Gaussian], switch: float, v_max: NDArray,
                a_max: NDArray) -> float:
    """Largest ``|v| / v_max`` or ``|a| / a_max`` of the plan's mean after ``switch`` (exact extrema).

    Each link counts while it is in force, up to the next link's start.
    """
    ends = [link.start for link in plan.links[1:]] + [np.inf]
    peak = 0.0
    for link, weights, until in zip(plan.links, link_weights, ends):
        knots = link.start + link.basis.knots
        used = (knots[1:] > switch) & (knots[:-1] < until)
        if np.any(used):
            max_v, max_a = link.basis.extrema(weights.mean)
            peak = max(peak, float(np.max(max_v[used] / v_max)), float(np.max(max_a[used] / a_max)))
    return peak


def _action(previous: str | None, current: str) -> str | None:
    """The gripper action from state ``previous`` (None: unknown, at the start) to ``current``, if any."""
    if previous == current:
        return None
    return "close" if current == "closed" else "open"


class SkillController:
    """The control phase for one skill execution (see the module docstring).

    Parameters
    ----------
    model : SkillModel
        A :class:`KPModel`, or any skill with the same interface (the ProMP baseline).
    gains : ControllerGains
    robot : PandaModel, optional
    limits : PandaLimits, optional
    dt : float
        Control period (s), used for the safety bounds and the torque rate limit.
    retiming : bool or RetimingOptions
        Online re-timing (off by default, so that a run is the offline-timed one unless asked;
        it needs a model with ``v_max``, ``a_max`` on an :class:`~kp_promp.basis.OptimalBasis`,
        others keep their timing).
    background : bool
        Compute new fusions and timings on a worker thread (call :meth:`close` at the end).
    compiled : bool
        Run the cycle on the compiled kernels of :mod:`kp_promp.kernels` (equal to the numpy
        cycle to rounding, 2 to 2.8 times less CPU time per cycle): compiles them here
        (:func:`kp_promp.kernels.warm_up`, a minute the first time, then seconds from numba's cache)
        and keeps numpy when numba is missing or ``KP_PROMP_NUMBA=0``; ``compiled`` then tells which runs.
    """

    def __init__(self, model: SkillModel, gains: ControllerGains = ControllerGains(), robot: PandaModel | None = None,
                 limits: PandaLimits | None = None, dt: float = 0.001, retiming: bool | RetimingOptions = False,
                 background: bool = False, compiled: bool = False):
        self.model, self.gains, self.dt = model, gains, dt
        self.compiled = compiled and kernels.warm_up()
        options = retiming if isinstance(retiming, RetimingOptions) else RetimingOptions(enabled=bool(retiming))
        possible = hasattr(model, "v_max") and type(model.basis) is OptimalBasis
        self.retiming = options if possible else replace(options, enabled=False)
        self._worker = LatestRequestWorker(self._background_update) if background else None
        self.robot = robot or PandaModel()
        self.limits = limits or self.robot.limits
        eye = np.eye(3)
        self.tracker = TrajectoryTracker(model.basis, gains.stiffness * eye, gains.position_damping * eye,
                                         gains.tracking_std**2 * eye, gains.velocity_tracking_std**2 * eye)
        self.guard = TorqueGuard(self.limits, dt)
        # constants of _compose: the task weights per Jacobian row (6,), the posture task (weight, target, gains)
        w_pos, w_ori, w_posture = 1.0 / gains.position_task_std**2, 1.0 / gains.orientation_task_std**2, \
            1.0 / gains.posture_task_std**2
        self._row_weights = np.repeat([w_pos, w_ori], 3)
        self._posture_weight, self._posture_hessian = w_posture, w_posture * np.eye(self.robot.nq)
        self._posture = (np.asarray(gains.posture, dtype=float), gains.posture_stiffness,
                         2.0 * np.sqrt(gains.posture_stiffness))
        self._no_payload = np.zeros(self.robot.nq)
        self.actions = {k: a for k in range(1, model.n_key_positions)
                        if (a := _action(model.gripper[k - 1], model.gripper[k])) is not None}
        self._rests = set(model.timing.rest_knots) | {model.n_key_positions - 1}
        self._orientation_gain = gains.orientation_gain * eye
        self._orientation_error = gains.orientation_error_std**2 * eye
        self._friction_amplitude = gains.friction_compensation * JOINT_FRICTION
        # the constants of the cycle as kernels.cycle_accelerations takes them (C-contiguous float arrays)
        self._kernel_constants = (
            *self.tracker.kernel_constants, self._orientation_gain, self._orientation_error,
            float(gains.max_angular_velocity), float(gains.orientation_damping), self._row_weights,
            self._posture_hessian, float(self._posture_weight), np.ascontiguousarray(self._posture[0], dtype=float),
            np.array(self._posture[1:], dtype=float),
            *(np.ascontiguousarray(limit, dtype=float)
              for limit in (self.limits.position_lower, self.limits.position_upper, self.limits.velocity)),
            float(dt), np.array(JOINT_BOUND_PARAMETERS, dtype=float))
        self._start: tuple[NDArray, NDArray] | None = None
        # what the fusion is conditioned on besides the frames: (context, component), replaced whole
        self._conditioning: tuple[NDArray | None, int | None] = (None, None)
        self._activation = ComponentActivation()
        self._poses: dict[str, Pose] = {}
        self._retiming_seconds = 0.0  # wall time of the last re-timing (sets the lead of the next)
        self._reset()

    def _reset(self) -> None:
        """The state of a run before it starts: phase 0, no gripper action done, no fusion yet."""
        self.phase, self._dwell, self._next_action, self._hold = 0.0, 0.0, 0, False
        self._holding_payload, self._closing = self.model.gripper[0] == "closed", False
        self._grasped = False  # a grasp (close action) in this run: the object poses are frozen until the next start
        self.guard.reset()
        self._active: PlanUpdate | None = None
        self._mailbox: PlanUpdate | None = None
        self.retimings = 0  # re-timings switched to in this run
        slowing = self.gains.phase_slowing_distance > 0.0
        self._phase_rate = PhaseRate(self.gains.phase_slowing_distance, self.gains.phase_rate_time_constant) \
            if slowing else None
        self.phase_rate: tuple[float, float] | None = (1.0, 0.0) if slowing else None  # (r, dr/dt) of the last cycle

    # -- set-up -------------------------------------------------------------------------------

    def start(self, q: NDArray, dq: NDArray, frame_poses: Mapping[str, Pose],
              context: ArrayLike | None = None) -> tuple[GripperEvent, ...]:
        """Begin at phase 0 from the measured state; returns the gripper state to set now.

        ``context`` (m,) is the task context ``s`` (required when the model has one); the
        component is chosen for it and the start position (section III-B).
        """
        context = self._checked_context(context)
        position, _, jacobian, _ = self.robot.kinematics(q, dq)
        self._start = (position, jacobian[:3] @ dq)
        self._position = position  # the end effector's, measured at the latest cycle
        self._activation = ComponentActivation()
        self._conditioning = (context, self._activation.update(self.model.component_weights(context, position)))
        self._reset()
        self.set_frames(frame_poses)
        return (GripperEvent(0, _action(None, self.model.gripper[0])),)

    def _checked_context(self, context: ArrayLike | None) -> NDArray | None:
        """The context as the model needs it: None without one, else finite (m,)."""
        if self.model.context_dim == 0:
            if context is not None and np.size(context) != 0:
                raise ValueError("context: the model was learned without context")
            return None
        if context is None:
            raise ValueError(f"context: the model needs a context of {self.model.context_dim} values")
        return finite_array(context, "context", shape=(self.model.context_dim,))

    @property
    def context(self) -> NDArray | None:
        """The task context the fusion is conditioned on (None: the model has none)."""
        return self._conditioning[0]

    @property
    def component(self) -> int | None:
        """The active mixture component (None before ``start``)."""
        return self._conditioning[1]

    @property
    def weights(self) -> Gaussian | None:
        """The fused weight Gaussian the cycle runs on (None before ``start``)."""
        return None if self._active is None else self._active.weights

    @property
    def orientations(self) -> tuple[OrientationGaussian, ...]:
        return () if self._active is None else self._active.orientations

    def reference_state(self) -> NDArray:
        """Planned position, velocity and acceleration (3, 3) now: the mean the cycle tracks.

        The fused mean on the plan at the current phase, with zero derivatives while the
        skill holds (at a rest knot or at the end), as the last cycle used it.
        """
        active = self._active
        index = active.plan.link_index(self.phase)
        link = active.plan.links[index]
        rows = link.basis.rows_at(self.phase - link.start)
        if self.phase_rate is not None:
            rows = scale_rows(rows, *self.phase_rate)
        state = rows @ active.link_weights[index].mean.reshape(-1, 3)
        if self._hold:
            state[1:] = 0.0
        return state

    @property
    def plan(self) -> Plan | None:
        """The timing the cycle runs on."""
        return None if self._active is None else self._active.plan

    def set_frames(self, frame_poses: Mapping[str, Pose]) -> bool:
        """Fuse the frames for new object poses (eq. 6), re-anchor the start, re-time if due.

        Ignored (returns False) from the first grasp (close action) of the run on, until the
        next ``start``: the object poses stay frozen. While the gripper holds the object it
        moves with the hand, and following it would drag the skill along; after the release
        the object lies where it was put (the drill in its box), and fusing that pose again
        would move the key positions of the object's frame that are still ahead (a step in
        the reference right after the release). A skill whose gripper is closed from the
        start (a push with closed fingers) grasped nothing and follows. With a background
        worker this only checks that every frame has a pose and submits them.
        """
        if self._active is not None and self._grasped:
            return False
        if self._worker is not None and self._active is not None:
            if isinstance(self.model, FramedMixture):
                self.model.check_frame_poses(frame_poses)  # a missing frame is refused here, as without the worker
            self._poses = dict(frame_poses)
            self._worker.submit(self._poses)
            return True
        self.hand_over(self.replan(frame_poses))
        self._poses = dict(frame_poses)
        if self._active is None:  # at start: the first fusion is in force at once
            self._active = self._mailbox
        return True

    def set_context(self, context: ArrayLike, frame_poses: Mapping[str, Pose] | None = None) -> bool:
        """Condition the skill on a new task context ``s`` (eq. 5), mid-motion.

        The component is chosen again for it and the arm's latest measured position at the
        current phase (section III-B, with hysteresis) and the
        fusion redone for ``frame_poses`` (default: the latest ones given; new ones are
        taken in the same fusion), as :meth:`set_frames` does for a pose:
        with a background worker it is submitted, else computed here, and the next cycle
        runs on it. Refused (ValueError) before ``start`` and for a context that is not
        ``context_dim`` finite values. After a grasp in this run the context is kept but
        nothing is fused (returns False), as for the frames.

        Parameters
        ----------
        context : array_like (m,)
        frame_poses : mapping of str to Pose, optional
        """
        if self._active is None:
            raise ValueError("set_context: not started")
        context = self._checked_context(context)
        component = self._activation.update(self.model.component_weights_at(context, self._position, self.phase))
        self._conditioning = (context, component)
        return self.set_frames(self._poses if frame_poses is None else frame_poses)

    def hand_over(self, update: PlanUpdate) -> None:
        """Publish ``update``: the next cycle runs on it (one reference assignment, any thread)."""
        self._mailbox = update

    def close(self) -> None:
        """Stop the background worker, if any."""
        if self._worker is not None:
            self._worker.close()

    def _background_update(self, frame_poses: Mapping[str, Pose], checkpoint) -> None:
        update = self.replan(frame_poses, checkpoint)
        checkpoint()  # a newer request came meanwhile: its update replaces this one
        self.hand_over(update)

    def replan(self, frame_poses: Mapping[str, Pose], checkpoint=lambda: None) -> PlanUpdate:
        """The update for new object poses: fusion (eq. 6, IV-B) and, when due, a re-timing.

        Based on the latest published update; safe to call off the control thread (it
        reads the phase, a float, and immutable updates only).
        """
        current = self._mailbox
        context, component = self._conditioning
        # off the control thread the compiled kernels (if warmed up) keep the interpreter lock free
        fast = {"compiled": True} if self._worker is not None and isinstance(self.model, FramedMixture) else {}
        fused = self.model.weight_distribution(frame_poses, context, component=component, **fast)
        if self._start is not None:
            phi, phi_d, _ = self.tracker.basis_matrices(0.0)
            noise = self.gains.start_std**2 * np.eye(6)
            fused = self.tracker.condition(fused, phi, phi_d, *self._start, noise=noise)
        checkpoint()
        orientations = self.model.key_orientations(frame_poses, context, component=component,
                                                   initial=() if current is None else current.orientations, **fast)
        means = np.array([o.mean for o in orientations])
        rotvecs = quat.relative_rotvec(means[:-1], means[1:])  # per segment, for the interpolation
        if current is None:
            plan = Plan.of_basis(self.model.basis, fused.mean[:3 * self.model.n_key_positions].reshape(-1, 3))
            return PlanUpdate(fused, orientations, rotvecs, plan, (fused,))
        plan = current.plan
        if len(plan.links) > 1 and self.phase < plan.links[-1].start:
            # a switch is still ahead: what leads up to it stays as it was, so that it stays continuous
            link_weights = current.link_weights[:-1] + (plan.links[-1].weights(fused),)
        else:
            link_weights = tuple(link.weights(fused) for link in plan.links)
        update = PlanUpdate(fused, orientations, rotvecs, plan, link_weights)
        keys = fused.mean[:3 * self.model.n_key_positions].reshape(-1, 3)
        # with a worker the switch lies ahead by the lead, or twice the last re-timing's wall time if longer
        lead = max(self.retiming.lead, 2.0 * self._retiming_seconds) if self._worker is not None else 0.0
        switch = self.phase + lead
        if not self.retiming.enabled or switch >= plan.duration:
            return update
        remaining = plan.key_times > switch
        moved = np.any(np.abs(keys[remaining] - plan.timing_keys[remaining]) > self.retiming.threshold)
        peak = _peak_ratio(plan, update.link_weights, switch, self.model.v_max, self.model.a_max)
        if not (moved or peak > 1.0 + self.retiming.limit_tolerance):
            return update
        checkpoint()
        begin = time.perf_counter()
        scale = 1.0 - self.retiming.margin  # re-timed for limits below the true ones (RetimingOptions.margin)
        # when no timing keeps the limits (a large push right before a key), one that breaks them less than now
        result = retimed_plan(plan, current.link_weights, fused, switch, scale * self.model.v_max,
                              scale * self.model.a_max, self.model.timing.rest_knots, self.model.timing.stops,
                              checkpoint, self.phase, compiled=bool(fast), accept_peak=max(peak, 1.0) / scale)
        self._retiming_seconds = time.perf_counter() - begin
        if result is None or result[0].duration - switch > self.retiming.max_stretch * self._offline_rest(plan, switch):
            return update
        new_plan, timing, first = result
        kept = current.link_weights[first:first + len(new_plan.links) - 1]
        return PlanUpdate(fused, orientations, rotvecs, new_plan, kept + (new_plan.links[-1].weights(fused),),
                          switch, update, timing)

    def _offline_rest(self, plan: Plan, t: float) -> float:
        """Duration (s) of the offline timing's rest from the point of the motion ``plan`` is at at ``t``
        (its key segment and the fraction along it, :meth:`Plan.fraction`)."""
        n, fraction = plan.fraction(t)
        knots = self.model.basis.knots
        return float(knots[-1] - knots[n] - fraction * (knots[n + 1] - knots[n]))

    def _adopt(self) -> bool:
        """At a cycle boundary: run on the latest published update from now on; whether it is a re-timing."""
        update = self._mailbox
        if update is self._active:
            return False
        if self._grasped:  # computed from a pose of before the grasp: the poses are frozen
            self._mailbox = self._active
            return False
        if update.switch is not None and self.phase > update.switch:  # too late for its timing
            update = update.fallback
        retimed = update.switch is not None
        self.retimings += retimed
        self._active = update
        return retimed

    # -- phase ---------------------------------------------------------------------------------

    def _advance(self, dt: float, knots: NDArray, step: float) -> tuple[tuple[GripperEvent, ...], bool]:
        """Move the phase on by ``step`` along the key times ``knots`` in a cycle of ``dt`` s (the dwell's
        clock); gripper events, whether to hold."""
        if self._dwell > 0.0:
            self._dwell = max(self._dwell - dt, 0.0)
            if self._dwell == 0.0 and self._closing:  # the gripper has closed: now carry the load
                self._holding_payload, self._closing = True, False
            return (), True
        target = min(self.phase + step, knots[-1])
        events = []
        for k in sorted(self.actions):
            if k >= self._next_action and self.phase < knots[k] <= target:
                events.append(GripperEvent(k, self.actions[k]))
                self._next_action = k + 1
                if k in self._rests:  # stop at the knot while the gripper acts
                    target, self._dwell = knots[k], self.gains.gripper_dwell
                    break
        self.phase = target
        for event in events:
            # the load is let go at once when opening, carried only once the gripper closed
            self._closing = event.action == "close" and self._dwell > 0.0
            self._holding_payload = event.action == "close" and not self._closing
            self._grasped = self._grasped or event.action == "close"  # frozen until the next start
        return tuple(events), self._dwell > 0.0 or self.phase >= knots[-1]

    def _update_phase_rate(self, active: PlanUpdate, position: NDArray, dt: float) -> tuple[float, float] | None:
        """The phase rate ``(r, dr/dt)`` for this cycle (:mod:`kp_promp.phase`); None without phase slowing.

        ``d`` is the distance of ``position`` (3,) from the reference's distribution at the
        phase before this cycle's step, with the expected tracking error ``Sigma_y`` added.
        """
        if self._phase_rate is None:
            return None
        index = active.plan.link_index(self.phase)
        link = active.plan.links[index]
        weights = active.link_weights[index]
        phi = self.tracker.basis_matrices(self.phase - link.start, basis=link.basis)[0]
        covariance = phi @ weights.covariance @ phi.T + self.tracker.noise[:3, :3]
        self.phase_rate = self._phase_rate.update(mahalanobis(position - phi @ weights.mean, covariance), dt)
        return self.phase_rate

    @property
    def done(self) -> bool:
        """At the end of the skill and no gripper action pending."""
        duration = self.model.basis.duration if self._active is None else self._active.plan.duration
        return self.phase >= duration and self._dwell == 0.0

    # -- one cycle -----------------------------------------------------------------------------

    def step(self, q: NDArray, dq: NDArray, dt: float | None = None,
             gripper_width: float | None = None) -> StepResult:
        """One control cycle at the measured joint state (7,), (7,).

        ``gripper_width`` (m, the two fingers' opening), when known, tells an empty grasp:
        fingers closed to less than :data:`EMPTY_GRIPPER_WIDTH` hold nothing, so no payload
        is carried (the real Franka Hand reports the same as a failed grasp).
        """
        dt = self.dt if dt is None else dt
        reason = self.guard.check_state(q, dq, dt)
        if reason is None and self._active is None:
            reason = "not started"
        if reason is not None:
            return StepResult(None, reason, self.phase)
        q, dq = np.asarray(q, dtype=float), np.asarray(dq, dtype=float)
        retimed = self._adopt()
        active = self._active
        position, rotation, jacobian, bias = self.robot.kinematics(q, dq)
        self._position = position
        rate = self._update_phase_rate(active, position, dt)
        events, hold = self._advance(dt, active.plan.key_times, dt if rate is None else rate[0] * dt)
        self._hold = hold
        index = active.plan.link_index(self.phase)
        accelerations = self._compiled_accelerations if self.compiled else self._accelerations
        ddq, reference, prior_reference, target = accelerations(active, index, q, dq, position, rotation, jacobian,
                                                                bias, hold, rate)
        torque = (self.robot.inverse_dynamics(q, dq, ddq) + self._payload_torque(jacobian, gripper_width)
                  + self._friction(dq + ddq * dt))
        command, reason = self.guard.apply(torque)
        return StepResult(command, reason, self.phase, events, position, reference, prior_reference, target,
                          self.done, retimed)

    def _accelerations(self, active: PlanUpdate, index: int, q: NDArray, dq: NDArray, position: NDArray,
                       rotation: NDArray, jacobian: NDArray, bias: NDArray, hold: bool,
                       rate: tuple[float, float] | None) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """Steps 3-4 of a cycle at the kinematics, on the plan's link ``index``: ``ddq`` (7,) of the
        composed tasks, the position reference and the prior's (3,), the orientation target (4,)."""
        twist = jacobian @ dq
        link = active.plan.links[index]
        tracking = self.tracker.command(active.link_weights[index], self.phase - link.start, position, twist[:3],
                                        hold, link.basis, rate)
        angular, target = self._angular_acceleration(active, rotation, twist[3:])
        ddq = self._compose(q, dq, jacobian, bias, tracking.acceleration, angular)
        return ddq, tracking.reference, tracking.prior_reference, target

    def _compiled_accelerations(self, active: PlanUpdate, index: int, q: NDArray, dq: NDArray, position: NDArray,
                                rotation: NDArray, jacobian: NDArray, bias: NDArray, hold: bool,
                                rate: tuple[float, float] | None) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """:meth:`_accelerations` in one call of :func:`kp_promp.kernels.cycle_accelerations`."""
        link, weights = active.plan.links[index], active.link_weights[index]
        n, blend = self._orientation_blend(active)
        start, end = active.orientations[n], active.orientations[n + 1]
        ddq, reference, prior, target = kernels.cycle_accelerations(
            self.tracker.rows(self.phase - link.start, hold, link.basis, rate), weights.mean, weights.covariance,
            position, rotation, jacobian, bias, q, dq, start.mean, start.covariance, end.covariance,
            active.rotvecs[n], blend, self._kernel_constants)
        d = position.shape[0]
        return ddq, reference[:d], prior[:d], target

    def _angular_acceleration(self, active: PlanUpdate, rotation: NDArray, omega: NDArray) -> tuple[NDArray, NDArray]:
        """The orientation task (3,): ``-D_ori (omega - omega_d)`` with eq. 10's ``omega_d`` towards the
        interpolated key orientation, and that target's mean (4,)."""
        target = self._orientation_target(active)
        omega_d = angular_velocity_command(quat.from_matrix(rotation), target, self._orientation_gain,
                                           self._orientation_error, self.gains.max_angular_velocity)
        return -self.gains.orientation_damping * (omega - omega_d), target.mean

    def _orientation_blend(self, active: PlanUpdate) -> tuple[int, float]:
        """The key segment n of the phase and how far the orientation has turned along it (0..1, smooth)."""
        if active.plan.offline:
            n, tau = self.model.basis.find_segment(self.phase)
            s = min(max(float(tau / self.model.basis.durations[n]), 0.0), 1.0)
        else:  # continuous across the switch (see Plan.fraction)
            n, s = active.plan.fraction(self.phase)
        return n, s * s * (3.0 - 2.0 * s)

    def _orientation_target(self, active: PlanUpdate) -> OrientationGaussian:
        """Key orientation interpolated along the current segment (smooth in the phase)."""
        n, blend = self._orientation_blend(active)
        start, end = active.orientations[n], active.orientations[n + 1]
        mean = quat.multiply(quat.exp(blend * active.rotvecs[n]), start.mean)
        return OrientationGaussian(mean, (1.0 - blend) * start.covariance + blend * end.covariance)

    def _compose(self, q: NDArray, dq: NDArray, jacobian: NDArray, bias: NDArray, linear: NDArray,
                 angular: NDArray) -> NDArray:
        """Product of the task Gaussians on ``ddq`` (weighted least squares), then bounded.

        ``min sum_i w_i |J_i ddq + Jdot_i dq - a_i|^2 + w_p |ddq - a_p|^2`` over the position and
        orientation rows ``i`` of the Jacobian (6, 7) and the posture task ``a_p``: the normal
        equations ``(J^T W J + w_p I) ddq = J^T W (a - Jdot dq) + w_p a_p``, ``W`` the diagonal
        of the rows' weights (the tasks' inverse variances).
        """
        target, stiffness, damping = self._posture
        weighted = jacobian.T * self._row_weights  # J^T W, (7, 6)
        hessian = weighted @ jacobian + self._posture_hessian
        gradient = weighted @ (np.concatenate([linear, angular]) - bias) \
            + self._posture_weight * (stiffness * (target - q) - damping * dq)
        ddq = solve_spd(hessian, gradient)
        lower, upper = joint_acceleration_bounds(q, dq, self.dt, self.limits)
        return np.minimum(np.maximum(ddq, lower), upper)

    def _friction(self, velocity: NDArray) -> NDArray:
        """Coulomb friction feedforward (7,) for the commanded joint velocity."""
        return self._friction_amplitude * np.tanh(velocity / self.gains.friction_velocity)

    def _payload_torque(self, jacobian: NDArray, gripper_width: float | None = None) -> NDArray:
        """Joint torques that carry the held payload's weight at the TCP (0 when nothing is held).

        Nothing is held before a grasp, after a release, or when the fingers closed on nothing.
        """
        empty = gripper_width is not None and math.isfinite(gripper_width) and gripper_width < EMPTY_GRIPPER_WIDTH
        if empty or not self._holding_payload or self.gains.payload_mass <= 0.0:
            return self._no_payload
        return self.gains.payload_mass * GRAVITY * jacobian[2]
