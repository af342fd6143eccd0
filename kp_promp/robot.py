"""The Franka Emika Panda: model files, names, limits and Pinocchio kinematics/dynamics.

One description shared by the controller, the recorder (forward kinematics) and the
MuJoCo bridge, so that all of them agree on joint order, frames and limits. The model
is the URDF of the ``example-robot-data`` wheel (data only).

Frames: positions are expressed in ``panda_link0`` (the robot base). The end-effector
frame is ``panda_hand_tcp``, 0.1034 m along the hand's z axis: the point between the
fingertips, as Franka's own TCP.

A real arm may name its joints and links with another prefix (franka_ros2's FR3 description:
``fr3_joint1``, ``fr3_link0``, ``fr3_hand_tcp``) and bring its own URDF (``/robot_description``):
:class:`FrankaNames` gives the names for a prefix and :class:`PandaModel` takes the URDF as text.
The constants below are the names of the bundled Panda (prefix ``panda``).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["ARM_JOINTS", "BASE_FRAME", "EE_FRAME", "FINGER_JOINTS", "JOINT_FRICTION", "JOINT_NAMES", "JOINT_PREFIXES",
           "FrankaNames", "PANDA_NAMES", "PandaLimits",
           "PandaModel", "READY_CONFIGURATION", "ROTOR_INERTIA", "TORQUE_LIMITS", "TORQUE_RATE_LIMIT",
           "link_kinematics", "panda_description_dir", "panda_limits", "panda_urdf_path"]

#: Joint-name prefixes of Franka's descriptions: the Panda (franka_ros, example-robot-data) and
#: the FR3 (franka_ros2's default).
JOINT_PREFIXES = ("panda", "fr3")


@dataclass(frozen=True)
class FrankaNames:
    """Joint and frame names of a Franka arm whose description uses ``prefix`` (``panda`` or ``fr3``)."""

    prefix: str = "panda"

    def __post_init__(self):
        if self.prefix not in JOINT_PREFIXES:
            raise ValueError(f"joint prefix must be one of {', '.join(JOINT_PREFIXES)}, got {self.prefix!r}")

    @property
    def arm_joints(self) -> tuple[str, ...]:
        return tuple(f"{self.prefix}_joint{i}" for i in range(1, 8))

    @property
    def finger_joints(self) -> tuple[str, ...]:
        return (f"{self.prefix}_finger_joint1", f"{self.prefix}_finger_joint2")

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Joint order of ``/joint_states``: the arm, then the fingers."""
        return self.arm_joints + self.finger_joints

    @property
    def base_frame(self) -> str:
        return f"{self.prefix}_link0"

    @property
    def ee_frame(self) -> str:
        return f"{self.prefix}_hand_tcp"


PANDA_NAMES = FrankaNames("panda")
ARM_JOINTS: tuple[str, ...] = PANDA_NAMES.arm_joints
FINGER_JOINTS: tuple[str, ...] = PANDA_NAMES.finger_joints
#: Joint order of ``/joint_states``.
JOINT_NAMES: tuple[str, ...] = PANDA_NAMES.joint_names
BASE_FRAME = PANDA_NAMES.base_frame
EE_FRAME = PANDA_NAMES.ee_frame
#: Franka's "ready" pose, the usual start configuration.
READY_CONFIGURATION = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
#: Joint torque limits (Nm), from Franka's datasheet.
TORQUE_LIMITS = np.array([87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0])
#: Joint torque rate limit (Nm/s), from Franka's datasheet.
TORQUE_RATE_LIMIT = 1000.0
#: Fully open finger joint position (m, per finger).
FINGER_OPEN = 0.04
#: Reflected rotor inertia of each arm joint (kg m^2), MuJoCo Menagerie's value for the Panda.
#: Not in the URDF; at the wrist it is ten times the link's own inertia.
ROTOR_INERTIA = 0.1
#: Coulomb friction of the arm joints (Nm): about the saturation level identified on the real
#: robot by Gaz et al. (IEEE RA-L 2019), half their ``phi_1``.
JOINT_FRICTION = np.array([0.27, 0.44, 0.32, 0.64, 0.42, 0.15, 0.28])


def panda_description_dir() -> Path:
    """``panda_description`` of the example-robot-data wheel (under ``cmeel.prefix``)."""
    relative = Path("cmeel.prefix", "share", "example-robot-data", "robots", "panda_description")
    for entry in map(Path, sys.path):
        candidate = entry / relative
        if (candidate / "urdf" / "panda.urdf").is_file():
            return candidate
    raise FileNotFoundError(
        "example-robot-data is not installed: no cmeel.prefix/share/example-robot-data/robots/panda_description "
        "on sys.path (pip install example-robot-data)")


def panda_urdf_path() -> Path:
    """The Panda URDF (arm, hand and fingers; collision meshes and boxes)."""
    return panda_description_dir() / "urdf" / "panda.urdf"


@dataclass(frozen=True)
class PandaLimits:
    """Joint limits of the 7 arm joints, read from the URDF; torques from Franka."""

    position_lower: NDArray
    position_upper: NDArray
    velocity: NDArray
    torque: NDArray
    torque_rate: float


@lru_cache(maxsize=1)
def _full_model():
    import pinocchio as pin
    return pin.buildModelFromUrdf(str(panda_urdf_path()))


def _limits_of(model, arm_joints: tuple[str, ...]) -> PandaLimits:
    idx = [model.getJointId(name) for name in arm_joints]
    q_idx = [model.joints[i].idx_q for i in idx]
    v_idx = [model.joints[i].idx_v for i in idx]
    return PandaLimits(position_lower=np.array(model.lowerPositionLimit[q_idx]),
                       position_upper=np.array(model.upperPositionLimit[q_idx]),
                       velocity=np.array(model.velocityLimit[v_idx]),
                       torque=TORQUE_LIMITS.copy(), torque_rate=TORQUE_RATE_LIMIT)


def panda_limits() -> PandaLimits:
    """Position and velocity limits of the bundled Panda's arm joints (URDF), torque limits (Franka)."""
    return _limits_of(_full_model(), ARM_JOINTS)


class PandaModel:
    """Pinocchio model of the arm with the fingers locked, and its end-effector frame.

    Parameters
    ----------
    urdf : str, optional
        The robot's URDF as text (e.g. from ``/robot_description``); default the bundled Panda.
        Meshes are not needed: only the kinematic and inertial elements are read.
    names : FrankaNames
        The joint and frame names the URDF uses (``fr3`` for franka_ros2's FR3).
    finger_position : float
        Finger joint position (m) at which the fingers are locked in the reduced model;
        their mass stays part of the hand.
    ee_frame : str, optional
        Frame controlled as the end effector; default ``<prefix>_hand_tcp``.
    rotor_inertia : float
        Reflected rotor inertia added to every arm joint (Pinocchio's ``armature``, which
        CRBA, RNEA and ABA account for).

    All methods take the 7 arm joint positions ``q`` (and velocities ``dq``) in the
    order of ``names.arm_joints``; Jacobians are in ``LOCAL_WORLD_ALIGNED`` (the base's
    axes at the frame's origin), the convention of the controller.
    """

    def __init__(self, finger_position: float = FINGER_OPEN, ee_frame: str | None = None,
                 rotor_inertia: float = ROTOR_INERTIA, *, urdf: str | None = None,
                 names: FrankaNames = PANDA_NAMES):
        import pinocchio as pin
        self._pin = pin
        if not np.isfinite(finger_position):
            raise ValueError(f"finger_position: must be a finite number, got {finger_position!r}")
        full = _full_model() if urdf is None else _model_from_urdf_text(urdf)
        missing = [name for name in names.joint_names if not full.existJointName(name)]
        if missing:
            raise ValueError(f"the robot description has no joints {missing}: is the joint prefix "
                             f"{names.prefix!r} the one it uses?")
        lock = [full.getJointId(name) for name in names.finger_joints]
        q_ref = pin.neutral(full)
        for joint in lock:
            q_ref[full.joints[joint].idx_q] = finger_position
        self.names = names
        self.limits = _limits_of(full, names.arm_joints)
        self.model = pin.buildReducedModel(full, lock, q_ref)
        self.model.armature[:] = rotor_inertia
        self.data = self.model.createData()
        ee_frame = names.ee_frame if ee_frame is None else ee_frame
        if not self.model.existFrame(ee_frame):
            raise ValueError(f"ee_frame: no frame {ee_frame!r} in the robot description")
        self.ee_frame = ee_frame
        self.ee_id = self.model.getFrameId(ee_frame)
        self.nq = self.model.nq
        if self.nq != len(names.arm_joints):
            raise ValueError(f"the robot description has {self.nq} joints besides the fingers, expected 7")

    def _check(self, q: ArrayLike, name: str = "q") -> NDArray:
        array = np.asarray(q, dtype=float)
        if array.shape != (self.nq,):
            raise ValueError(f"{name}: expected {self.nq} arm joint values, got shape {array.shape}")
        return array

    def forward_kinematics(self, q: ArrayLike) -> tuple[NDArray, NDArray]:
        """End-effector position (3,) and rotation matrix (3, 3) in the base frame."""
        pin = self._pin
        pin.framesForwardKinematics(self.model, self.data, self._check(q))
        placement = self.data.oMf[self.ee_id]
        return placement.translation.copy(), placement.rotation.copy()

    def kinematics(self, q: ArrayLike, dq: ArrayLike) -> tuple[NDArray, NDArray, NDArray, NDArray]:
        """Everything the controller needs about the end effector at ``(q, dq)``.

        Returns
        -------
        position : ndarray (3,)
        rotation : ndarray (3, 3)
        jacobian : ndarray (6, 7)
            Linear rows first, then angular (LOCAL_WORLD_ALIGNED).
        bias_acceleration : ndarray (6,)
            ``Jdot dq``: the frame's classical acceleration at zero joint acceleration.
        """
        pin = self._pin
        q, dq = self._check(q), self._check(dq, "dq")
        frame = pin.ReferenceFrame.LOCAL_WORLD_ALIGNED
        pin.forwardKinematics(self.model, self.data, q, dq, np.zeros(self.nq))
        placement = pin.updateFramePlacement(self.model, self.data, self.ee_id).homogeneous  # the one frame needed
        jacobian = pin.computeFrameJacobian(self.model, self.data, q, self.ee_id, frame)
        bias = pin.getFrameClassicalAcceleration(self.model, self.data, self.ee_id, frame).vector
        return placement[:3, 3].copy(), placement[:3, :3].copy(), jacobian.copy(), np.array(bias)

    def inverse_dynamics(self, q: ArrayLike, dq: ArrayLike, ddq: ArrayLike, gravity: bool = False) -> NDArray:
        """Joint torques ``M(q) ddq + C(q, dq) dq (+ g(q))`` by RNEA, shape (7,).

        With ``gravity=False`` (default) the gravity torque is left out, as the Panda's
        own controller compensates it.
        """
        pin = self._pin
        q, dq, ddq = self._check(q), self._check(dq, "dq"), self._check(ddq, "ddq")
        tau = pin.rnea(self.model, self.data, q, dq, ddq)
        if not gravity:
            tau = tau - pin.computeGeneralizedGravity(self.model, self.data, q)
        return np.array(tau)

    def forward_dynamics(self, q: ArrayLike, dq: ArrayLike, tau: ArrayLike,
                         gravity_compensated: bool = True) -> NDArray:
        """Joint accelerations by ABA for torques ``tau`` (gravity compensated by default)."""
        pin = self._pin
        q, dq, tau = self._check(q), self._check(dq, "dq"), self._check(tau, "tau")
        if gravity_compensated:
            tau = tau + pin.computeGeneralizedGravity(self.model, self.data, q)
        return np.array(pin.aba(self.model, self.data, q, dq, tau))


def _model_from_urdf_text(urdf: str):
    """Pinocchio model of a URDF given as text; a clear ``ValueError`` if it is not one."""
    import pinocchio as pin
    try:
        return pin.buildModelFromXML(urdf)
    except (RuntimeError, ValueError) as error:
        raise ValueError(f"the robot description is not a usable URDF: {str(error).splitlines()[0][:200]}") from None


def link_kinematics(urdf: str | None = None):
    """Forward kinematics of every link of the robot (arm, hand, fingers), as the tree tf publishes.

    As ``robot_state_publisher`` lays it out: one transform per joint of the URDF, from its parent
    link to its child link (the pose of the child link's frame in the parent link's frame). The
    tree comes from the URDF's joints, the numbers from Pinocchio's forward kinematics of the full
    model (fingers free): ``oMf[parent]^-1 oMf[child]`` of the links' frames. Chained from the root
    (``panda_link0``) the transforms give each link's pose in the base, e.g. ``panda_hand_tcp`` as
    :meth:`PandaModel.forward_kinematics` does.

    Parameters
    ----------
    urdf : str, optional
        The robot description as text (e.g. from ``/robot_description``); default the bundled Panda.

    Returns
    -------
    joints : tuple of str
        The moving joints (revolute, continuous, prismatic) in the URDF's order.
    fixed : list of (parent, child, translation (3,), rotation (3, 3))
        The fixed joints' transforms; they never change (``/tf_static``).
    transforms : callable
        ``transforms(positions)``, with ``positions`` a mapping joint name -> position (rad, m),
        returns ``[(parent, child, translation, rotation), ...]`` for every moving joint in
        ``positions`` (a mimic joint missing from it follows its joint), as robot_state_publisher
        publishes only the joints a JointState names. ``ValueError`` for a non-finite position.
    """
    import xml.etree.ElementTree as ElementTree

    import pinocchio as pin
    text = panda_urdf_path().read_text(encoding="utf-8") if urdf is None else urdf
    model = _full_model() if urdf is None else _model_from_urdf_text(urdf)
    try:
        root = ElementTree.fromstring(text)
    except ElementTree.ParseError as error:
        raise ValueError(f"the robot description is not a usable URDF: {error}") from None
    data = model.createData()
    q0 = pin.neutral(model)
    frame = {}

    def frame_id(link: str) -> int:
        if link not in frame:
            if not model.existFrame(link, pin.FrameType.BODY):
                raise ValueError(f"the robot description has no link {link!r}")
            frame[link] = model.getFrameId(link, pin.FrameType.BODY)
        return frame[link]

    def relative(parent: str, child: str) -> tuple[str, str, NDArray, NDArray]:
        placement = data.oMf[frame_id(parent)].actInv(data.oMf[frame_id(child)])
        return parent, child, placement.translation.copy(), placement.rotation.copy()

    fixed_joints, moving = [], []  # moving: (name, parent, child, q index, nq, mimic (joint, factor, offset))
    for joint in root.findall("joint"):
        kind, links = joint.get("type"), (joint.find("parent"), joint.find("child"))
        if kind not in ("fixed", "revolute", "continuous", "prismatic") or any(e is None for e in links):
            continue  # floating and planar joints carry no position of their own in a JointState
        parent, child = (e.get("link") for e in links)
        if kind == "fixed":
            fixed_joints.append((parent, child))
            continue
        pin_joint = model.joints[model.getJointId(joint.get("name"))]
        mimic = joint.find("mimic")
        mimic = None if mimic is None else (mimic.get("joint"), float(mimic.get("multiplier", 1.0)),
                                            float(mimic.get("offset", 0.0)))
        moving.append((joint.get("name"), parent, child, pin_joint.idx_q, pin_joint.nq, mimic))
    pin.framesForwardKinematics(model, data, q0)
    fixed = [relative(parent, child) for parent, child in fixed_joints]

    def transforms(positions) -> list[tuple[str, str, NDArray, NDArray]]:
        q = q0.copy()
        present = []
        for name, parent, child, index, nq, mimic in moving:
            if name in positions:
                value = float(positions[name])
            elif mimic is not None and mimic[0] in positions:
                value = mimic[1] * float(positions[mimic[0]]) + mimic[2]
            else:
                continue
            if not np.isfinite(value):
                raise ValueError(f"joint {name}: non-finite position {value!r}")
            q[index:index + nq] = (np.cos(value), np.sin(value)) if nq == 2 else value  # continuous: cos, sin
            present.append((parent, child))
        pin.framesForwardKinematics(model, data, q)
        return [relative(parent, child) for parent, child in present]

    return tuple(m[0] for m in moving), fixed, transforms
