"""``PandaScene``: the physics of the scene as a plain Python object, without ROS.

The node (:mod:`sim_bridge.node`) is a thin layer over this class, and tests and the
user-study simulation drive it directly::

    scene = PandaScene("demo3", seed=1)
    for _ in range(1000):                     # one second at 1 kHz
        state = scene.step(np.zeros(7))       # torques, gravity excluded
    scene.gripper(True)                       # grasp with the force limit

Conventions: joint vectors of length 9 follow :data:`kp_promp.robot.JOINT_NAMES` (7 arm
joints, then the two fingers); commands are the 7 arm torques (Nm) *without* gravity,
which the sim compensates as the Panda's controller does; poses are in ``panda_link0``.

Divergence: MuJoCo resets its data by itself when the physics blows up (a NaN, an infinite or
huge position, velocity or acceleration: its ``mjWARN_BADQPOS``/``BADQVEL``/``BADQACC``
warnings), to the model's reference configuration (all joints 0) and time 0, and says so only
on stderr. :meth:`PandaScene.step` watches those warning counters and the state's finiteness
after every step; on a divergence it restarts the scene at the scenario's start with the clock
running on, engages the brakes and records a :class:`Divergence` in :attr:`PandaScene.divergences`.

One clock: a scene's time never goes back. A new scene starts at ``start_time`` (0 by default);
:meth:`PandaScene.reset` restarts the scenario with the clock running on, one control period
after the current time (the restart is a new state, so it has a new stamp, as the divergence
recovery's restart at the end of its step has): the stamps of a node's messages (and the log times
of a bag recorded at sim time) run on across resets. Everything timed within a scenario (the
pusher, the camera's captures) counts from its start; the physics does not depend on the absolute
time, so the same seed and commands give the same run after a reset as from a fresh scene, to the
rounding of the time. Hand wrenches beyond ``max_hand_force`` / ``max_hand_torque``
are refused before they can make it diverge.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from kp_promp.robot import ARM_JOINTS, BASE_FRAME, EE_FRAME, JOINT_NAMES, TORQUE_LIMITS
from kp_promp.transforms import Pose
from kp_promp.validation import finite_array
from sim_bridge.camera import CameraConfig, DrillCamera, DrillMeasurement
from sim_bridge.geometry import mj_quat, ros_quat
from sim_bridge.model import FINGER_OPEN_WIDTH, JOINT_DAMPING, build_model
from sim_bridge.scenarios import (BOXES, DRILL_HEIGHT, PUSHER_PARK, TABLE_TOP, Scenario, box_frame_point,
                                  make_scenario)

__all__ = ["Divergence", "DrillStatus", "PandaScene", "SimState"]

#: Frames in which a hand wrench may be given: the base's axes, or the TCP's own.
WRENCH_FRAMES = (BASE_FRAME, EE_FRAME)
_TOPPLE_TILT = np.deg2rad(45.0)
#: MuJoCo's warnings of a diverging simulation (each resets its data); contiguous indices
_BAD_STATE = slice(int(mujoco.mjtWarning.mjWARN_BADQPOS), int(mujoco.mjtWarning.mjWARN_BADQACC) + 1)


@dataclass(frozen=True, eq=False)
class SimState:
    """The robot's state at sim ``time`` (s), arrays (9,) in :data:`JOINT_NAMES` order.

    ``effort`` is the torque (Nm) or force (N) of each joint's motor, gravity
    compensation included, as the Panda's joint torque sensors report it.
    """

    time: float
    position: NDArray
    velocity: NDArray
    effort: NDArray


@dataclass(frozen=True)
class Divergence:
    """The physics diverged in the step that ended at sim ``time`` (s), for ``reason``."""

    time: float
    reason: str


@dataclass(frozen=True, eq=False)
class DrillStatus:
    """Where the drill is, for scoring a pick and a place.

    Attributes
    ----------
    pose : Pose
        True pose of the drill frame.
    held : bool
        Touching both fingers.
    box : str or None
        Name of the box the drill rests in (centre of mass over the box floor, lower
        than the drill is tall above it, not touching the fingers), else None.
    tilt : float
        Angle between the drill's z axis and the vertical (rad).
    toppled : bool
        Tilted by more than 45 degrees.
    off_table : bool
        Centre of mass below the table top: it fell off the table.
    touching : frozenset of str
        Bodies in contact with the drill.
    """

    pose: Pose
    held: bool
    box: str | None
    tilt: float
    toppled: bool
    off_table: bool
    touching: frozenset[str]


class PandaScene:
    """The Panda, the table, the boxes, the drill and the pusher in MuJoCo.

    Parameters
    ----------
    scenario : str or Scenario
        Preset name (see :data:`sim_bridge.scenarios.SCENARIO_NAMES`) or a scenario.
    seed : int
        Seeds every random element (camera noise and drop-outs, the ``random`` layout).
    control_period : float
        Duration (s) of one :meth:`step`.
    substeps : int
        Physics steps per control period.
    grasp_force : float
        Force limit (N) with which the fingers squeeze (Franka's hand: up to 70 N).
    gripper_speed : float
        Speed (m/s) at which the opening width changes.
    camera : CameraConfig, optional
        Model of the wrist camera's drill pose estimates.
    brake_damping : float
        Joint damping (Nm s/rad) while the brakes are engaged.
    joint_friction : bool
        Model the arm joints' Coulomb friction (:data:`kp_promp.robot.JOINT_FRICTION`); also an
        attribute that can be changed at any time.
    max_hand_force, max_hand_torque : float
        Largest hand wrench (N, Nm, Euclidean norms) :meth:`set_hand_wrench` accepts; see there.
    start_time : float
        Sim time (s) at which the scene starts (a node that builds a new scene on a reset carries
        its clock on with it).

    Attributes
    ----------
    divergences : list of Divergence
        Every divergence since the last :meth:`reset`, oldest first.
    task : str
        The task of the scene (class attribute; task scenes subclass this one, :mod:`sim_bridge.tasks`).
    task_objects : tuple of str
        Objects of a task scene whose true poses :meth:`task_poses` gives (class attribute).
    """

    task = "drill"
    task_objects: tuple[str, ...] = ()

    def __init__(self, scenario: str | Scenario = "demo1", seed: int = 0, control_period: float = 0.001,
                 substeps: int = 1, grasp_force: float = 30.0, gripper_speed: float = 0.1,
                 camera: CameraConfig | None = None, brake_damping: float = 500.0, joint_friction: bool = True,
                 max_hand_force: float = 200.0, max_hand_torque: float = 20.0, start_time: float = 0.0):
        if not (isinstance(substeps, (int, np.integer)) and substeps >= 1):
            raise ValueError(f"substeps: expected a positive integer, got {substeps!r}")
        ranges = {"control_period": (control_period, 1e-4, 0.02), "grasp_force": (grasp_force, 1.0, 140.0),
                  "gripper_speed": (gripper_speed, 0.001, 0.5), "brake_damping": (brake_damping, 1.0, 1e5),
                  "max_hand_force": (max_hand_force, 0.0, math.inf),
                  "max_hand_torque": (max_hand_torque, 0.0, math.inf), "start_time": (start_time, 0.0, 1e9)}
        for name, (value, low, high) in ranges.items():
            if not (np.isfinite(value) and low <= value <= high):
                raise ValueError(f"{name}: expected {low}..{high}, got {value!r}")
        self.control_period = float(control_period)
        self.substeps = int(substeps)
        timestep = self.control_period / self.substeps
        if not 1e-5 <= timestep <= 0.01:  # the range build_model accepts, said with the caller's names
            raise ValueError(f"control_period / substeps: {timestep:g} s per physics step, expected 1e-05..0.01 s")
        self.model = self._build_model(timestep)
        self._friction = self.model.dof_frictionloss.copy()
        self.joint_friction = joint_friction
        self.data = mujoco.MjData(self.model)
        self.data.time = float(start_time)
        self._new = True  # the first reset starts the scenario at start_time, every later one after it
        self._bad_state = self.data.warning.number[_BAD_STATE]  # a live view of MuJoCo's counters
        self.camera_config = camera or CameraConfig()
        self.grasp_force = float(grasp_force)
        self.gripper_speed = float(gripper_speed)
        self.brake_damping = float(brake_damping)
        self.max_hand_force = float(max_hand_force)
        self.max_hand_torque = float(max_hand_torque)
        self._index_model()
        self.seed = _seed(seed)
        self.scenario = make_scenario(scenario, self.seed)
        self.reset()

    @property
    def joint_friction(self) -> bool:
        """Whether the arm joints have their Coulomb friction (settable)."""
        return self._joint_friction

    @joint_friction.setter
    def joint_friction(self, on: bool) -> None:
        self._joint_friction = bool(on)
        self.model.dof_frictionloss[:] = self._friction if self._joint_friction else 0.0

    # ------------------------------------------------------------------ setup
    def _build_model(self, timestep: float) -> mujoco.MjModel:
        """The scene's MuJoCo model (a task scene adds its bodies here, see :mod:`sim_bridge.tasks`)."""
        return build_model(timestep)

    def _index_model(self) -> None:
        model = self.model
        joints = [model.joint(name) for name in JOINT_NAMES]
        self._qpos = _as_slice([j.qposadr[0] for j in joints])
        self._dof = _as_slice([j.dofadr[0] for j in joints])
        self._arm_dof = np.array([j.dofadr[0] for j in joints[:len(ARM_JOINTS)]])
        self._arm_actuators = np.array([model.actuator(f"{name}_motor").id for name in ARM_JOINTS])
        self._gripper_actuator = model.actuator("gripper").id
        drill_joint = model.joint("drill_free")
        self._drill_qpos = drill_joint.qposadr[0]
        self._drill_dof = drill_joint.dofadr[0]
        self._drill_body = model.body("drill").id
        self._hand_body = model.body("panda_hand").id
        self._tcp_body = model.body(EE_FRAME).id
        self._pusher_mocap = model.body("pusher").mocapid[0]
        self._finger_bodies = {model.body("panda_leftfinger").id, model.body("panda_rightfinger").id}

    def reset(self, scenario: str | Scenario | None = None, seed: int | None = None) -> SimState:
        """Start over: arm at the scenario's start configuration, hand open, drill in place, camera
        primed, brakes released.

        The clock runs on (it never goes back, see the module docstring): the scenario starts one
        control period after the current time (a new scene's first reset: at ``start_time``), and
        its timing (the pusher's push, the camera's captures) counts from there. ``None`` keeps the
        current scenario (or seed). Returns the initial state.
        """
        self.seed = self.seed if seed is None else _seed(seed)
        self.scenario = make_scenario(self.scenario if scenario is None else scenario, self.seed)
        self.divergences: list[Divergence] = []
        self._start(self.time if self._new else self.time + self.control_period)
        self._new = False
        self.brake(False)
        return self.state()

    def _start(self, time: float) -> None:
        """The scenario's start at sim ``time``: arm, hand open, drill, pusher, camera; inputs cleared."""
        model, data = self.model, self.data
        mujoco.mj_resetData(model, data)  # also zeroes MuJoCo's warning counters
        data.time = time
        data.qpos[self._qpos] = np.concatenate([self.scenario.start_configuration, [FINGER_OPEN_WIDTH / 2] * 2])
        self._set_free_pose(self.scenario.drill)
        self.gripper(False)
        data.ctrl[self._gripper_actuator] = FINGER_OPEN_WIDTH
        self._push, self._push_origin = self.scenario.push, time
        data.mocap_pos[self._pusher_mocap] = PUSHER_PARK if self._push is None else self._push.position(0.0)
        self._hand_force = np.zeros(3)
        self._hand_torque = np.zeros(3)
        self._wrench_active = False
        self._torque = np.zeros(7)
        self.camera = DrillCamera(self.camera_config, np.random.default_rng((self.seed, 1)))
        mujoco.mj_forward(model, data)
        self.camera.prime(data.time, *self._camera_view())

    def _camera_view(self) -> tuple[Pose, NDArray, NDArray, NDArray]:
        """What the camera model needs: drill pose, its centre of mass, the hand's pose."""
        data = self.data
        return (self.drill_pose(), data.xipos[self._drill_body].copy(), data.xpos[self._hand_body].copy(),
                data.xmat[self._hand_body].reshape(3, 3).copy())

    def _set_free_pose(self, pose: Pose) -> None:
        address = self._drill_qpos
        self.data.qpos[address:address + 3] = pose.position
        self.data.qpos[address + 3:address + 7] = mj_quat(pose.orientation)
        self.data.qvel[self._drill_dof:self._drill_dof + 6] = 0.0

    # ------------------------------------------------------------------ inputs
    def step(self, torque: ArrayLike | None = None) -> SimState:
        """Advance one control period with the arm torques ``torque`` (7,) in Nm, gravity excluded.

        ``None`` means zero torque. Torques are saturated at the Panda's limits; while
        the brakes are engaged the command is ignored. Raises ``ValueError`` for a wrong
        shape or a non-finite value (nothing is applied then). If the physics diverges the
        scene restarts (see the module docstring) and the state returned is the restart's.
        """
        if torque is None:
            self._torque = np.zeros(7)
        else:
            torque = np.asarray(torque, dtype=float)
            if torque.shape != (7,) or not np.isfinite(torque).all():
                finite_array(torque, "torque", shape=(7,))  # raises with the reason
            self._torque = np.minimum(np.maximum(torque, -TORQUE_LIMITS), TORQUE_LIMITS)
        data = self.data
        data.ctrl[self._arm_actuators] = 0.0 if self.braked else self._torque
        self._update_gripper()
        if self._wrench_active:
            self._apply_hand_wrench()
        if self._push is not None:
            data.mocap_pos[self._pusher_mocap] = self._push.position(data.time - self._push_origin
                                                                     + self.control_period)
        end = data.time + self.control_period
        mujoco.mj_step(self.model, data, nstep=self.substeps)
        if self._bad_state.any() or not (math.isfinite(data.qpos @ data.qpos) and math.isfinite(data.qvel @ data.qvel)):
            self._recover(end)
        elif self.camera.due(data.time):
            self.camera.update(data.time, *self._camera_view())
        return self.state()

    def _recover(self, time: float) -> None:
        """After a divergence in the step ending at ``time``: the scenario's start, braked, recorded."""
        bad = [(mujoco.mjtWarning(_BAD_STATE.start + k), int(self.data.warning.lastinfo[_BAD_STATE.start + k]))
               for k in np.flatnonzero(self._bad_state)]
        if bad:  # MuJoCo has already reset its data (to all joints 0, time 0): say what it saw
            warning, index = bad[0]  # a qpos index for BADQPOS, else a dof index
            model = self.model
            joint = (np.searchsorted(model.jnt_qposadr, index, side="right") - 1
                     if warning == mujoco.mjtWarning.mjWARN_BADQPOS else model.dof_jntid[index])
            reason = (f"MuJoCo: {mujoco.mju_warningText(warning, index).partition('. ')[0]} "
                      f"(joint {model.joint(int(joint)).name})")
        else:
            reason = "non-finite joint positions or velocities"
        self.divergences.append(Divergence(time, f"{reason}; restarted at the start of scenario "
                                                 f"{self.scenario.name!r}, brakes engaged"))
        self._start(time)
        self.brake(True)

    def gripper(self, grasp: bool) -> None:
        """Close with the grasp force limit (``True``), or open fully (``False``).

        The fingers move at ``gripper_speed`` over the following steps; closing on an
        object stops there and squeezes it with ``grasp_force``.
        """
        self._grasping = bool(grasp)
        self._width_target = 0.0 if self._grasping else FINGER_OPEN_WIDTH
        self.model.actuator_forcerange[self._gripper_actuator] = [-self.grasp_force, self.grasp_force]

    def _update_gripper(self) -> None:
        # ramp the servo's set point at the gripper's speed, as the hand's motor does
        ctrl = self.data.ctrl[self._gripper_actuator]
        change = float(np.clip(self._width_target - ctrl, -self.gripper_speed * self.control_period,
                               self.gripper_speed * self.control_period))
        self.data.ctrl[self._gripper_actuator] = ctrl + change

    def set_hand_wrench(self, force: ArrayLike, torque: ArrayLike = (0.0, 0.0, 0.0),
                        frame: str = BASE_FRAME) -> None:
        """Push at the TCP with ``force`` (3,) N and ``torque`` (3,) Nm, held until changed.

        The wrench acts at the origin of ``panda_hand_tcp`` on the hand, as a person's
        hand on the gripper. ``frame`` gives the axes of the vectors: ``panda_link0``
        (the base's) or ``panda_hand_tcp`` (the TCP's own, at the time of the call).

        Raises ``ValueError`` (and changes nothing) for a non-finite value, an unknown frame, or
        a force or torque whose norm exceeds ``max_hand_force`` / ``max_hand_torque``: a
        person's push is far below them, and a wrench of 1e6 N makes the physics diverge.
        """
        force = finite_array(force, "force", shape=(3,))
        torque = finite_array(torque, "torque", shape=(3,))
        if frame not in WRENCH_FRAMES:
            raise ValueError(f"frame: expected one of {WRENCH_FRAMES}, got {frame!r}")
        for name, vector, limit, unit in (("force", force, self.max_hand_force, "N"),
                                          ("torque", torque, self.max_hand_torque, "Nm")):
            size = _norm(vector)
            if size > limit:
                raise ValueError(f"{name}: |{name}| = {size:.3g} {unit} exceeds the bound max_hand_{name} = "
                                 f"{limit:g} {unit}")
        if frame == EE_FRAME:
            rotation = self.data.xmat[self._tcp_body].reshape(3, 3)
            force, torque = rotation @ force, rotation @ torque
        self._hand_force, self._hand_torque = force, torque
        self._apply_hand_wrench()
        self._wrench_active = bool(force.any() or torque.any())  # a zero wrench is applied once, then skipped

    def _apply_hand_wrench(self) -> None:
        # MuJoCo applies xfrc_applied at the body's centre of mass: move the torque there
        (lx, ly, lz) = self.data.xpos[self._tcp_body] - self.data.xipos[self._hand_body]
        fx, fy, fz = self._hand_force
        moment = (ly * fz - lz * fy, lz * fx - lx * fz, lx * fy - ly * fx)
        self.data.xfrc_applied[self._hand_body, :3] = self._hand_force
        self.data.xfrc_applied[self._hand_body, 3:] = self._hand_torque + moment

    def brake(self, engaged: bool) -> None:
        """Engage the brakes (commands ignored, strong joint damping) or release them."""
        self.braked = bool(engaged)
        self.model.dof_damping[self._arm_dof] = self.brake_damping if self.braked else JOINT_DAMPING

    def set_drill_pose(self, pose: Pose) -> None:
        """Put the drill at ``pose`` at rest (for tests and scripted scenes)."""
        self._set_free_pose(pose)
        mujoco.mj_forward(self.model, self.data)

    def show(self, positions: ArrayLike, drill: Pose, pusher: ArrayLike | None = None) -> None:
        """Pose the scene kinematically, without physics (to replay a recorded run).

        ``positions`` (9,) are the joint positions in the order of ``JOINT_NAMES``.
        """
        self.data.qpos[self._qpos] = finite_array(positions, "positions", shape=(len(JOINT_NAMES),))
        self.data.qvel[self._dof] = 0.0
        if pusher is not None:
            self.data.mocap_pos[self._pusher_mocap] = pusher
        self.set_drill_pose(drill)

    # ------------------------------------------------------------------ outputs
    @property
    def time(self) -> float:
        return float(self.data.time)

    def state(self) -> SimState:
        data = self.data
        effort = data.qfrc_actuator[self._dof] + data.qfrc_gravcomp[self._dof]
        return SimState(float(data.time), data.qpos[self._qpos].copy(), data.qvel[self._dof].copy(), effort)

    @property
    def applied_torque(self) -> NDArray:
        """The last commanded arm torques after saturation (7,), zero while braked."""
        return np.zeros(7) if self.braked else self._torque.copy()

    @property
    def gripper_width(self) -> float:
        """Opening width (m): the sum of the two finger joints."""
        return float(self.data.qpos[self._qpos][7:].sum())

    @property
    def grasping(self) -> bool:
        return self._grasping

    def tcp_pose(self) -> Pose:
        """True pose of ``panda_hand_tcp``."""
        return Pose(self.data.xpos[self._tcp_body].copy(), ros_quat(self.data.xquat[self._tcp_body]))

    def drill_pose(self) -> Pose:
        """True pose of the drill frame."""
        return Pose(self.data.xpos[self._drill_body].copy(), ros_quat(self.data.xquat[self._drill_body]))

    def task_status(self) -> dict | None:
        """Ground truth of a task scene for scoring, as JSON data (the drill's is :meth:`drill_status`)."""
        return None

    def task_poses(self) -> dict[str, Pose]:
        """True poses of the :attr:`task_objects` (the sim node publishes each on ``<name>/pose``)."""
        return {}

    def camera_measurements(self) -> list[DrillMeasurement]:
        """The wrist camera's drill estimates delivered since the last call (see :mod:`camera`)."""
        return self.camera.take()

    def pusher_position(self) -> NDArray:
        return self.data.mocap_pos[self._pusher_mocap].copy()

    def drill_status(self) -> DrillStatus:
        """Contacts and placement of the drill (see :class:`DrillStatus`)."""
        touching, fingers = self._drill_contacts()
        pose = self.drill_pose()
        tilt = float(np.arccos(np.clip(pose.rotation[2, 2], -1.0, 1.0)))
        com = self.data.xipos[self._drill_body]
        return DrillStatus(pose=pose, held=len(fingers) == 2, box=None if fingers else self._box_of(com),
                           tilt=tilt, toppled=bool(tilt > _TOPPLE_TILT), off_table=bool(com[2] < TABLE_TOP),
                           touching=frozenset(touching))

    def _drill_contacts(self) -> tuple[set[str], set[int]]:
        model, data = self.model, self.data
        touching, fingers = set(), set()
        for geom1, geom2 in zip(data.contact.geom1[:data.ncon], data.contact.geom2[:data.ncon]):
            bodies = (model.geom_bodyid[geom1], model.geom_bodyid[geom2])
            if self._drill_body not in bodies:
                continue
            other = bodies[1] if bodies[0] == self._drill_body else bodies[0]
            touching.add(model.body(other).name if other else "table")  # the world's only colliding geom
            if other in self._finger_bodies:
                fingers.add(int(other))
        return touching, fingers

    @staticmethod
    def _box_of(com: NDArray) -> str | None:
        for name, box in BOXES.items():
            local = box_frame_point(box, com)
            if np.all(np.abs(local[:2]) <= box.inner_half) and 0.0 <= local[2] <= DRILL_HEIGHT:
                return name
        return None


def _as_slice(indices: list[int]) -> slice | NDArray:
    """Contiguous indices as a slice (cheap views), others as an index array."""
    if indices == list(range(indices[0], indices[0] + len(indices))):
        return slice(indices[0], indices[0] + len(indices))
    return np.array(indices)


def _norm(vector: NDArray) -> float:
    """Euclidean norm without overflow for finite entries up to the largest double (inf beyond)."""
    scale = float(np.abs(vector).max())
    return scale * float(np.linalg.norm(vector / scale)) if scale > 0.0 else 0.0


def _seed(seed) -> int:
    if not (isinstance(seed, (int, np.integer)) and not isinstance(seed, bool) and seed >= 0):
        raise ValueError(f"seed: expected a non-negative integer, got {seed!r}")
    return int(seed)
