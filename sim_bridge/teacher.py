"""A scripted teacher who guides the gravity-compensated arm by the hand (kinesthetic teaching).

The teacher's hand is an impedance: it pulls the TCP towards where the person means it to be
with a spring, a damper and a slow integral (a person takes up the weight of a held object),
limited to what a hand pushes gently with, plus a physiological tremor. Where the person
means the hand to be moves along straight minimum-jerk strokes between the waypoints of a
plan, with human-like variations drawn from a seeded generator (:class:`TeachingStyle`):
the speed changes from stroke to stroke, some strokes stop half-way (hesitation), some
overshoot and are corrected, key positions are placed with some error, and the person
waits before saying "insert here".

The plan (:func:`teaching_plan`) has the paper's 5 key positions: the start pose, the
pre-grasp above the drill and the grasp (the gripper closes there) for the pick, the pose
above the box and the release (the gripper opens there) for the place; a lift after the
grasp is a via point, not a key position. All poses come from :mod:`sim_bridge.scenarios`.

Two drivers share the logic (:class:`HandTeacher`, which turns a robot state into a hand
wrench and events):

* :func:`teach_in_scene` runs it on a :class:`~sim_bridge.sim.PandaScene` without ROS and
  returns the key positions and the full trajectory (for the user-study simulation);
* the ``sim_teacher`` node publishes ``/sim/hand_wrench`` from ``/joint_states`` and calls
  ``/kp_recorder/start_demo``, ``insert_here``, ``finish_demo`` and ``/gripper/command``.
"""

from __future__ import annotations

import sys
from collections import deque
from dataclasses import dataclass, field, fields

import numpy as np
import pinocchio as pin
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from kp_promp.demonstration import Demonstration, KeyPose
from kp_promp.robot import PandaModel
from kp_promp.transforms import Pose, interpolate
from sim_bridge.geometry import MIN_JERK_PEAK, min_jerk, perturbed
from sim_bridge.scenarios import ABOVE_BOX_POSES, GRASP_IN_DRILL, PREGRASP_IN_DRILL, RELEASE_POSES, Scenario

__all__ = ["EVENTS", "HandCommand", "HandTeacher", "TeachingResult", "TeachingStyle", "Waypoint", "main",
           "teach_in_scene", "teaching_plan"]

#: Events a teacher emits, in the order a driver must handle them.
EVENTS = ("start_demo", "grasp", "release", "insert_here", "finish_demo")


@dataclass(frozen=True)
class TeachingStyle:
    """How the simulated person teaches; every random draw comes from the teacher's seed.

    Attributes
    ----------
    speed : float
        Mean peak hand speed of a stroke (m/s).
    speed_variability : float
        Standard deviation of the log of a stroke's speed factor.
    angular_speed : float
        Peak turning speed of the hand (rad/s).
    hesitation_probability : float
        Probability that a stroke stops half-way for a while.
    hesitation_duration : tuple of float
        Range (s) of such a pause.
    correction_probability : float
        Probability that a stroke overshoots its goal and is corrected.
    overshoot : float
        Overshoot distance (m) of such a stroke.
    placement_noise : float
        Standard deviation (m, per axis) of where a key position is placed.
    orientation_noise : float
        Standard deviation (rad, per axis) of a key orientation.
    dwell : tuple of float
        Range (s) of the wait at a key position before "insert here".
    tremor_force : float
        Amplitude (N) of the physiological tremor (8-12 Hz).
    drift : float
        Standard deviation (m) of the slow wander of the hand around its goal.
    stiffness, damping, load_gain : float
        The hand's impedance: N/m, N s/m, and integral gain N/(m s) that takes up a load.
    rotational_stiffness, rotational_damping : float
        Nm/rad and Nm s/rad.
    max_force, max_torque : float
        Limits (N, Nm) of the hand's push.
    settle_tolerance : float
        Distance (m) to a key goal, and speed (m/s) x 10, below which the person is satisfied.
    insert_keys : bool
        Say "insert here" at key positions (key-position teaching); False teaches a full
        trajectory between start_demo and finish_demo.
    """

    speed: float = 0.12
    speed_variability: float = 0.25
    angular_speed: float = 0.6
    hesitation_probability: float = 0.25
    hesitation_duration: tuple[float, float] = (0.3, 1.0)
    correction_probability: float = 0.2
    overshoot: float = 0.015
    placement_noise: float = 0.003
    orientation_noise: float = 0.03
    dwell: tuple[float, float] = (0.4, 1.0)
    tremor_force: float = 0.4
    drift: float = 0.001
    stiffness: float = 600.0
    damping: float = 60.0
    load_gain: float = 1200.0
    rotational_stiffness: float = 12.0
    rotational_damping: float = 1.0
    max_force: float = 40.0
    max_torque: float = 4.0
    settle_tolerance: float = 0.004
    insert_keys: bool = True

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            values = value if isinstance(value, tuple) else (value,)
            if any(not np.isfinite(v) or v < 0 for v in values):
                raise ValueError(f"style {item.name}: expected finite non-negative values, got {value!r}")
        if self.speed <= 0 or self.angular_speed <= 0 or self.stiffness <= 0 or self.settle_tolerance <= 0:
            raise ValueError("style: speed, angular_speed, stiffness and settle_tolerance must be positive")
        for name in ("hesitation_duration", "dwell"):
            low, high = getattr(self, name)
            if low > high:
                raise ValueError(f"style {name}: expected (low, high), got {(low, high)}")
        if not (self.hesitation_probability <= 1 and self.correction_probability <= 1):
            raise ValueError("style: probabilities must be in [0, 1]")


@dataclass(frozen=True, eq=False)
class Waypoint:
    """A pose of the plan: a key position (``key``) or a via point; ``action`` grasp/release.

    ``stop``: the person says "insert here" twice without moving, so the two key positions are
    identical and the skill rests there (a stop, :mod:`kp_promp.timing`). In-process
    (:func:`teach_in_scene`) both events read the same state; through the recorder the two calls
    read two joint states micrometres apart, and the recorder stores the first pose again (its
    ``stop_distance``, :mod:`kp_promp.ros.recorder`).
    """

    name: str
    pose: Pose
    key: bool = True
    action: str | None = None
    stop: bool = False


def teaching_plan(scenario: Scenario, lift: float = 0.10) -> list[Waypoint]:
    """Waypoints after the start pose: pre-grasp, grasp, a lift, above the box, release.

    The start pose itself (the first key position) is wherever the arm is when teaching
    starts. ``lift`` (m) is the height of the via point straight above the grasp.
    """
    drill = scenario.drill
    grasp = drill * GRASP_IN_DRILL
    return [Waypoint("pregrasp", drill * PREGRASP_IN_DRILL),
            Waypoint("grasp", grasp, action="grasp"),
            Waypoint("lift", grasp.translated([0.0, 0.0, lift]), key=False),
            Waypoint("above_box", ABOVE_BOX_POSES[scenario.box]),
            Waypoint("release", RELEASE_POSES[scenario.box], action="release")]


@dataclass(frozen=True, eq=False)
class HandCommand:
    """The hand's wrench at the TCP in the base's axes: force (3,) N, torque (3,) Nm; events now."""

    force: NDArray
    torque: NDArray
    events: tuple[str, ...] = ()


@dataclass
class _Activity:
    """A piece of the script: move the goal from ``start`` to ``end`` in ``duration``, or hold."""

    duration: float
    start: Pose
    end: Pose
    until_settled: bool = False
    events: tuple[str, ...] = ()


class HandTeacher:
    """Turns the robot's state into the teacher's hand wrench, following a plan.

    Parameters
    ----------
    plan : list of Waypoint
        What to show after the start pose (see :func:`teaching_plan`).
    style : TeachingStyle
    seed : int
        Seeds the style's random draws.
    model : PandaModel, optional
        Kinematics used to see the hand (the person's eyes).

    Call :meth:`update` with the sim time and the 9 joint positions and velocities, at a
    steady rate (e.g. 200 Hz); it returns the wrench to apply and the events (see
    :data:`EVENTS`) the driver must carry out now. :attr:`done` turns true after
    ``finish_demo``. Everything is timed from the first update (the sim's clock runs on across
    resets), so a demonstration does not depend on when it starts.
    """

    def __init__(self, plan: list[Waypoint], style: TeachingStyle = TeachingStyle(), seed: int = 0,
                 model: PandaModel | None = None, settle_timeout: float = 3.0):
        self.plan = list(plan)
        self.style = style
        self.model = model or PandaModel()
        self.settle_timeout = settle_timeout
        self._rng = np.random.default_rng(seed)
        self._script: deque[_Activity] = deque()
        self._started = False
        self._activity_start = self._origin = 0.0
        self._last_t: float | None = None
        self._load = np.zeros(3)
        self._drift = np.zeros(3)
        self._tremor = self._tremor_parameters()
        self.done = False

    # ------------------------------------------------------------------ the script
    def _tremor_parameters(self) -> tuple[NDArray, NDArray, NDArray]:
        frequencies = self._rng.uniform(8.0, 12.0, 2)
        phases = self._rng.uniform(0.0, 2 * np.pi, 2)
        directions = self._rng.normal(size=(2, 3))
        return frequencies, phases, directions / np.linalg.norm(directions, axis=1, keepdims=True)

    def _build_script(self, start: Pose) -> None:
        style, rng = self.style, self._rng
        hold = self._hold
        self._script.append(hold(start, rng.uniform(*style.dwell), ("start_demo",)))
        self._script.append(hold(start, 0.3, ("insert_here",) if style.insert_keys else ()))
        goal = start
        for waypoint in self.plan:
            target = self._placed(waypoint) if waypoint.key else waypoint.pose
            self._script.extend(self._strokes(goal, target))
            goal = target
            if waypoint.key or waypoint.action:
                self._script.extend(self._at_key(goal, waypoint))
        self._script.append(hold(goal, 0.2, ("finish_demo",)))

    @staticmethod
    def _hold(pose: Pose, duration: float, events: tuple[str, ...] = (), settle: bool = False) -> _Activity:
        return _Activity(duration, pose, pose, settle, events)

    def _placed(self, waypoint: Waypoint) -> Pose:
        """Where the person actually puts a key position: the plan's pose with placement error."""
        return perturbed(waypoint.pose, self._rng, self.style.placement_noise, self.style.orientation_noise)

    def _strokes(self, start: Pose, end: Pose) -> list[_Activity]:
        """Strokes from ``start`` to ``end``: maybe a hesitation half-way, maybe an overshoot."""
        style, rng = self.style, self._rng
        speed = style.speed * float(np.exp(rng.normal(0.0, style.speed_variability)))
        strokes, position = [], start
        if rng.random() < style.hesitation_probability:
            halfway = interpolate(start, end, rng.uniform(0.3, 0.7))
            strokes += [_Activity(self._stroke_time(position, halfway, speed), position, halfway),
                        self._hold(halfway, rng.uniform(*style.hesitation_duration))]
            position = halfway
        if rng.random() < style.correction_probability:
            direction = end.position - position.position
            beyond = end.translated(style.overshoot * direction / max(np.linalg.norm(direction), 1e-9))
            strokes.append(_Activity(self._stroke_time(position, beyond, speed), position, beyond))
            position = beyond
        strokes.append(_Activity(self._stroke_time(position, end, speed), position, end))
        return strokes

    def _stroke_time(self, start: Pose, end: Pose, speed: float) -> float:
        distance = float(np.linalg.norm(end.position - start.position))
        angle = float(np.linalg.norm((Rotation.from_quat(end.orientation) * Rotation.from_quat(
            start.orientation).inv()).as_rotvec()))
        return max(MIN_JERK_PEAK * distance / speed, MIN_JERK_PEAK * angle / self.style.angular_speed, 0.4)

    def _at_key(self, goal: Pose, waypoint: Waypoint) -> list[_Activity]:
        style, rng = self.style, self._rng
        activities = [self._hold(goal, self.settle_timeout, settle=True),
                      self._hold(goal, rng.uniform(*style.dwell), (waypoint.action,) if waypoint.action else ())]
        if waypoint.action:  # let the fingers close or open before going on
            activities.append(self._hold(goal, 0.8))
        if waypoint.key and style.insert_keys:
            inserts = ("insert_here",) * (2 if waypoint.stop else 1)
            activities.append(self._hold(goal, rng.uniform(0.2, 0.5), inserts))
        return activities

    # ------------------------------------------------------------------ the hand
    def update(self, t: float, q: ArrayLike, dq: ArrayLike) -> HandCommand:
        """The hand wrench for the state at sim time ``t`` (s); ``q``, ``dq`` (9,) or (7,)."""
        q, dq = np.asarray(q, dtype=float)[:7], np.asarray(dq, dtype=float)[:7]
        position, rotation, jacobian, _ = self.model.kinematics(q, dq)
        twist = jacobian @ dq
        if not self._started:
            self._started, self._activity_start, self._origin = True, t, t
            self._build_script(Pose.from_rotation(position, rotation))
        dt = 0.0 if self._last_t is None else max(t - self._last_t, 0.0)
        self._last_t = t
        events = self._advance(t, position, twist)
        if self.done:
            return HandCommand(np.zeros(3), np.zeros(3), events)
        goal = self._goal(t)
        return HandCommand(*self._wrench(t, dt, goal, position, rotation, twist), events)

    def _advance(self, t: float, position: NDArray, twist: NDArray) -> tuple[str, ...]:
        """Finish the current activity if it is over; return its events."""
        events: list[str] = []
        while self._script:
            activity = self._script[0]
            elapsed = t - self._activity_start
            settled = (activity.until_settled and
                       np.linalg.norm(activity.end.position - position) < self.style.settle_tolerance and
                       np.linalg.norm(twist[:3]) < 10 * self.style.settle_tolerance)
            if elapsed < activity.duration and not settled:
                break
            events.extend(activity.events)
            self._script.popleft()
            self._activity_start = t
            if not self._script:
                self.done = True
        return tuple(events)

    def _goal(self, t: float) -> Pose:
        activity = self._script[0]
        s = min((t - self._activity_start) / activity.duration, 1.0) if activity.duration > 0 else 1.0
        return interpolate(activity.start, activity.end, min_jerk(s))

    def _wrench(self, t: float, dt: float, goal: Pose, position: NDArray, rotation: NDArray,
                twist: NDArray) -> tuple[NDArray, NDArray]:
        style = self.style
        # slow wander of the goal (Ornstein-Uhlenbeck, 0.5 s) and tremor at 8-12 Hz
        decay = np.exp(-dt / 0.5)
        self._drift = decay * self._drift + np.sqrt(1 - decay ** 2) * self._rng.normal(0.0, style.drift, 3)
        error = goal.position + self._drift - position
        self._load = np.clip(self._load + style.load_gain * error * dt, -style.max_force / 2, style.max_force / 2)
        frequencies, phases, directions = self._tremor
        tremor = style.tremor_force * (np.sin(2 * np.pi * frequencies * (t - self._origin) + phases) @ directions)
        force = style.stiffness * error - style.damping * twist[:3] + self._load + tremor
        torque = (style.rotational_stiffness * pin.log3(goal.rotation @ rotation.T)
                  - style.rotational_damping * twist[3:])
        return _limit(force, style.max_force), _limit(torque, style.max_torque)


def _limit(vector: NDArray, norm: float) -> NDArray:
    length = float(np.linalg.norm(vector))
    return vector if length <= norm else vector * (norm / length)


# ---------------------------------------------------------------------- without ROS
@dataclass(eq=False)
class TeachingResult:
    """One demonstration taught through the physics.

    Attributes
    ----------
    scenario : Scenario
    key_positions : list of KeyPose
        As the recorder stores them: TCP pose, gripper, ``stamp`` s since start_demo.
    time : ndarray (T,)
        Sample times (s since start_demo) of the trajectory.
    joint_positions : ndarray (T, 9)
    tcp_positions : ndarray (T, 3)
    tcp_orientations : ndarray (T, 4)
        Quaternions x, y, z, w.
    gripper_width : ndarray (T,)
    drill_start : Pose
        True drill pose at start_demo.
    """

    scenario: Scenario
    key_positions: list[KeyPose] = field(default_factory=list)
    time: NDArray = field(default_factory=lambda: np.zeros(0))
    joint_positions: NDArray = field(default_factory=lambda: np.zeros((0, 9)))
    tcp_positions: NDArray = field(default_factory=lambda: np.zeros((0, 3)))
    tcp_orientations: NDArray = field(default_factory=lambda: np.zeros((0, 4)))
    gripper_width: NDArray = field(default_factory=lambda: np.zeros(0))
    drill_start: Pose | None = None

    def demonstration(self, source: str = "<teacher>") -> Demonstration:
        """The key positions as the recorder stores them, with the drill's pose at start_demo."""
        return Demonstration(tuple(self.key_positions), {"drill": self.drill_start}, np.zeros(0),
                             self.joint_positions[0, :7].copy(), source)

    def document(self) -> dict:
        """The demonstration document of ``msg_schemas/demonstration.schema.json``."""
        return self.demonstration().to_document()


def teach_in_scene(scene, teacher: HandTeacher, update_period: float = 0.005, sample_period: float = 0.01,
                   timeout: float = 120.0) -> TeachingResult:
    """Teach one demonstration on ``scene`` (a :class:`~sim_bridge.sim.PandaScene`) as it is now.

    The arm gets no effort command (gravity compensation only); the teacher's wrench is
    updated every ``update_period`` s and the trajectory sampled every ``sample_period``
    s of sim time. Raises ``TimeoutError`` if the teacher is not done after ``timeout`` s.
    """
    result = TeachingResult(scenario=scene.scenario)
    every = max(1, int(round(update_period / scene.control_period)))
    sample_every = max(1, int(round(sample_period / scene.control_period)))
    samples: list[tuple] = []
    start = scene.time
    step, state = 0, scene.state()
    while not teacher.done:
        if scene.time - start > timeout:
            raise TimeoutError(f"teacher not done after {timeout} s of sim time")
        if step % every == 0:
            command = teacher.update(state.time, state.position, state.velocity)
            scene.set_hand_wrench(command.force, command.torque)
            for event in command.events:
                _handle_event(scene, event, result, start)
        if result.drill_start is not None and step % sample_every == 0:
            tcp = scene.tcp_pose()
            samples.append((state.time - start, state.position, tcp.position, tcp.orientation, scene.gripper_width))
        state = scene.step()  # the hand's wrench and the gripper's set point leave the state as it is
        step += 1
    scene.set_hand_wrench(np.zeros(3))
    if samples:
        times, q, positions, orientations, widths = map(np.array, zip(*samples))
        result.time, result.joint_positions, result.tcp_positions = times - times[0], q, positions
        result.tcp_orientations, result.gripper_width = orientations, widths
    return result


def _handle_event(scene, event: str, result: TeachingResult, start: float) -> None:
    if event == "start_demo":
        result.drill_start = scene.drill_pose()
    elif event in ("grasp", "release"):
        scene.gripper(event == "grasp")
    elif event == "insert_here":
        state = scene.state()
        result.key_positions.append(KeyPose(scene.tcp_pose(), "closed" if scene.grasping else "open",
                                            state.time - start))


# ---------------------------------------------------------------------- the ROS node
def main(argv: list[str] | None = None) -> int:
    """``sim_teacher``: teach the configured scenarios through the sim and the recorder."""
    from sim_bridge.teacher_node import run  # here, so that the teacher's logic does not need rclpy
    return run(sys.argv if argv is None else argv)
