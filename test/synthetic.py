"""Synthetic key-position demonstrations with known structure, for the core's tests.

A pick-and-place that is rigid in the drill frame for the pick (pre-grasp, grasp) and
rigid in the base frame for the place (above box, release), from a start pose that
varies a little. Optional noise on every key position.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from kp_promp.demonstration import Demonstration, KeyPose
from kp_promp.transforms import Pose

TOP_DOWN = Rotation.from_quat([1.0, 0.0, 0.0, 0.0])
GRASP_IN_DRILL = np.array([0.02, 0.0, 0.185])
PREGRASP_IN_DRILL = GRASP_IN_DRILL + [0.0, 0.0, 0.12]
START = np.array([0.31, 0.0, 0.49])
ABOVE_BOX = np.array([0.28, 0.45, 0.40])
RELEASE = np.array([0.28, 0.45, 0.25])
GRIPPER = ("open", "open", "closed", "closed", "open")


def drill_pose(x: float, y: float, yaw: float) -> Pose:
    return Pose(np.array([x, y, 0.0]), Rotation.from_euler("z", yaw).as_quat())


def random_drill_poses(rng: np.random.Generator, n: int) -> list[Pose]:
    return [drill_pose(rng.uniform(0.36, 0.64), rng.uniform(-0.48, -0.20), rng.uniform(-0.9, 1.0)) for _ in range(n)]


def pick_and_place(drill: Pose, rng: np.random.Generator | None = None, noise: float = 0.0,
                   orientation_noise: float = 0.0, source: str = "<synthetic>") -> Demonstration:
    """Five key poses: start, pre-grasp and grasp (drill frame), above box and release (base)."""
    yaw = Rotation.from_quat(drill.orientation)
    grasp_orientation = (yaw * TOP_DOWN).as_quat()
    poses = [(START, TOP_DOWN.as_quat()), (drill.apply(PREGRASP_IN_DRILL), grasp_orientation),
             (drill.apply(GRASP_IN_DRILL), grasp_orientation), (ABOVE_BOX, TOP_DOWN.as_quat()),
             (RELEASE, TOP_DOWN.as_quat())]
    keys = []
    for (position, orientation), gripper in zip(poses, GRIPPER):
        if rng is not None and noise:
            position = position + rng.normal(scale=noise, size=3)
        if rng is not None and orientation_noise:
            orientation = (Rotation.from_rotvec(rng.normal(scale=orientation_noise, size=3))
                           * Rotation.from_quat(orientation)).as_quat()
        keys.append(KeyPose(Pose(np.asarray(position, float), np.asarray(orientation, float)), gripper))
    return Demonstration(tuple(keys), {"drill": drill}, source=source)


def demo_set(seed: int, n: int = 8, noise: float = 0.002, orientation_noise: float = 0.01) -> list[Demonstration]:
    rng = np.random.default_rng(seed)
    return [pick_and_place(p, rng, noise, orientation_noise, source=f"demo{k}.json")
            for k, p in enumerate(random_drill_poses(rng, n))]


# -- a plate-pushing skill whose key positions follow the task context s = (plate x, plate y) ----------------

PLATE_CONTEXT = ("plate.x", "plate.y")
#: Key positions relative to the plate (behind it, lowered, pushed through, lifted), after a fixed start.
PUSH_OFFSETS = np.array([[-0.10, 0.0, 0.15], [-0.10, 0.0, 0.05], [0.02, 0.0, 0.05], [0.02, 0.0, 0.15]])


def plate_pushing(plate_xy, source: str = "<synthetic>", gripper: str = "open") -> Demonstration:
    """Start, then four key positions that move rigidly with the plate; context = plate x, y."""
    plate = np.array([plate_xy[0], plate_xy[1], 0.0])
    positions = [START, *(plate + PUSH_OFFSETS)]
    keys = tuple(KeyPose(Pose(np.asarray(p, float), TOP_DOWN.as_quat()), gripper) for p in positions)
    return Demonstration(keys, {}, np.array(plate_xy, float), source=source, context_names=PLATE_CONTEXT)


def plate_demo_set(seed: int, n: int = 8, gripper: str = "open") -> list[Demonstration]:
    """Plate pushes for random plate positions; ``gripper`` the state throughout (pushing with closed fingers)."""
    rng = np.random.default_rng(seed)
    return [plate_pushing((rng.uniform(0.40, 0.60), rng.uniform(-0.20, 0.20)), f"plate{k}.json", gripper)
            for k in range(n)]


# -- two modes of pick-and-place that differ by start configuration and box -------------------------------------

#: Per mode the start joint configuration (the READY one turned about joint 1) and the box to place in.
MODE_STARTS = (np.array([-0.35, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]),
               np.array([0.35, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]))
MODE_BOXES = (np.array([0.28, 0.45, 0.25]), np.array([0.56, 0.40, 0.25]))


def two_mode_demo_set(seed: int, counts=(5, 3), joint_noise: float = 0.03, noise: float = 0.002
                      ) -> list[Demonstration]:
    """Pick-and-place demonstrations: mode m starts near ``MODE_STARTS[m]`` and places in ``MODE_BOXES[m]``.

    The start key position is the forward kinematics of the (perturbed) start configuration,
    which the demonstration stores too; the drill poses are random in both modes.
    """
    from kp_promp.robot import PandaModel
    robot, rng = PandaModel(), np.random.default_rng(seed)
    demos = []
    for mode, count in enumerate(counts):
        for k in range(count):
            q = MODE_STARTS[mode] + rng.normal(scale=joint_noise, size=7)
            start = robot.forward_kinematics(q)[0]
            drill = random_drill_poses(rng, 1)[0]
            base = pick_and_place(drill, rng, noise, source=f"mode{mode}_{k}.json")
            box = MODE_BOXES[mode]
            positions = [start, *[kp.pose.position for kp in base.key_poses[1:3]], box + [0.0, 0.0, 0.15], box]
            keys = tuple(KeyPose(Pose(np.asarray(p, float), kp.pose.orientation), kp.gripper)
                         for p, kp in zip(positions, base.key_poses))
            demos.append(Demonstration(keys, base.frames, start_joint_positions=q, source=base.source))
    return demos
