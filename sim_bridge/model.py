"""The MuJoCo model of the scene, built at run time from the Panda URDF and the scene constants.

The robot is the ``example-robot-data`` URDF (the same file Pinocchio loads, so the two
kinematics agree to rounding): its ``<visual>`` elements (Collada meshes MuJoCo cannot
read) are dropped, the collision meshes are used for contact and display, fixed links
are kept as bodies (``fusestatic`` off) so that ``panda_hand_tcp`` exists.

Physics choices, and why:

* Arm joints get the reflected rotor inertia of the robot description
  (:data:`kp_promp.robot.ROTOR_INERTIA`, MuJoCo Menagerie's 0.1 kg m^2), a viscous damping
  of 1 Nm s/rad (Menagerie's) and the Coulomb friction :data:`kp_promp.robot.JOINT_FRICTION`
  (about the saturation level identified on the real robot by Gaz et al., IEEE RA-L 2019),
  so that an arm in gravity compensation stays where a hand leaves it. The controller's
  Pinocchio model has the rotor inertia but no damping, and compensates only part of the
  friction: a realistic model error.
* Gravity compensation inside the sim, as the Panda's own controller does: every moving
  robot body has ``gravcomp = 1`` (MuJoCo applies the exact anti-gravity force at each
  body's centre of mass). A held object is *not* compensated (no payload configured).
* The arm is driven by 7 torque motors clamped at the Panda's torque limits. The two
  fingers are coupled by an equality constraint (one motor and a rack on the real hand)
  and driven through a tendon equal to the opening width by a position servo whose
  force is limited to the grasp force: closing on an object squeezes it with that force.
* Robot links do not collide with each other (the real robot's self-collision avoidance
  is not modelled); they collide with the table, the boxes, the drill and the pusher.
* Finger pads have a rubber-like friction of 1.2 and torsional friction; the drill holds
  by friction only (no welds). The ``implicitfast`` integrator keeps the stiff grasp and
  the brake damping stable at a 1 ms step.
"""

from __future__ import annotations

import re
from functools import lru_cache
from typing import Callable

import mujoco
import numpy as np

from kp_promp.robot import (ARM_JOINTS, FINGER_JOINTS, JOINT_FRICTION, ROTOR_INERTIA, TORQUE_LIMITS,
                            panda_description_dir, panda_urdf_path)
from sim_bridge.camera import CAMERA_IN_HAND, CameraConfig
from sim_bridge.scenarios import BOXES, DRILL_PARTS, PUSHER_HALF_SIZE, PUSHER_PARK, TABLE_TOP, BoxSpec

__all__ = ["ARMATURE", "FINGER_OPEN_WIDTH", "GRIPPER_KP", "GRIPPER_KV", "JOINT_DAMPING", "SceneTask",
           "build_model", "world_geom"]

#: Reflected rotor inertia (kg m^2) of each arm joint: the robot description's.
ARMATURE = ROTOR_INERTIA
#: Viscous damping (Nm s/rad) of each arm joint.
JOINT_DAMPING = 1.0
#: Opening width (m) of the fully open hand (two fingers of 0.04 m each).
FINGER_OPEN_WIDTH = 0.08
#: Gripper position servo on the opening width: stiffness (N/m) and damping (N s/m).
GRIPPER_KP = 3000.0
GRIPPER_KV = 100.0
_FINGER_ARMATURE = 0.05
_ROBOT_BODIES_WITHOUT_GRAVITY = ("panda_link1", "panda_link2", "panda_link3", "panda_link4", "panda_link5",
                                 "panda_link6", "panda_link7", "panda_link8", "panda_hand", "panda_hand_tcp",
                                 "panda_leftfinger", "panda_rightfinger")
# contact groups: robot geoms touch the world, never each other
_ROBOT_CONTYPE, _ROBOT_CONAFFINITY = 2, 1
_WORLD_CONTYPE, _WORLD_CONAFFINITY = 1, 3
_PAD_FRICTION = (1.2, 0.02, 0.0001)
_OBJECT_FRICTION = (0.5, 0.005, 0.0001)


def _urdf_text() -> str:
    text = panda_urdf_path().read_text()
    text = re.sub(r"<visual>.*?</visual>", "", text, flags=re.S)
    text = text.replace("package://example-robot-data/robots/panda_description/", f"{panda_description_dir()}/")
    compiler = '<mujoco><compiler fusestatic="false" discardvisual="false" strippath="false"/></mujoco>'
    return re.sub(r"(<robot[^>]*>)", r"\1" + compiler, text, count=1)


def _configure_robot(spec: mujoco.MjSpec) -> None:
    for name in _ROBOT_BODIES_WITHOUT_GRAVITY:
        spec.body(name).gravcomp = 1.0
    for name, friction in zip(ARM_JOINTS, JOINT_FRICTION):
        joint = spec.joint(name)
        joint.armature, joint.damping[0], joint.frictionloss = ARMATURE, JOINT_DAMPING, friction
    for name in FINGER_JOINTS:
        spec.joint(name).armature = _FINGER_ARMATURE
    for geom in spec.geoms:
        geom.contype, geom.conaffinity = _ROBOT_CONTYPE, _ROBOT_CONAFFINITY
        geom.rgba = [0.92, 0.92, 0.94, 1.0]
    for side in ("left", "right"):
        finger = spec.body(f"panda_{side}finger")
        geoms = list(finger.geoms)
        for index, geom in enumerate(geoms):
            geom.name = f"panda_{side}finger_geom{index}"
            geom.rgba = [0.15, 0.15, 0.15, 1.0]
        pad = geoms[-1]  # the URDF's last finger box is the rubber tip
        pad.name = f"panda_{side}finger_pad"
        pad.friction, pad.condim, pad.priority = _PAD_FRICTION, 4, 2
    for equality in spec.equalities:  # the URDF's mimic: make the finger coupling stiff
        equality.solref = [0.005, 1.0]
    # the wrist camera looks along the hand's z; MuJoCo cameras look along their -z
    spec.body("panda_hand").add_camera(name="wrist_camera", pos=list(CAMERA_IN_HAND),
                                       xyaxes=[0, -1, 0, -1, 0, 0], fovy=CameraConfig.vfov_deg)


def _add_actuators(spec: mujoco.MjSpec) -> None:
    for name, limit in zip(ARM_JOINTS, TORQUE_LIMITS):
        spec.add_actuator(name=f"{name}_motor", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT,
                          ctrllimited=True, ctrlrange=[-limit, limit], gear=[1, 0, 0, 0, 0, 0])
    tendon = spec.add_tendon(name="gripper_width")
    for name in FINGER_JOINTS:
        tendon.wrap_joint(name, 1.0)
    gripper = spec.add_actuator(name="gripper", target="gripper_width", trntype=mujoco.mjtTrn.mjTRN_TENDON,
                                ctrllimited=True, ctrlrange=[0.0, FINGER_OPEN_WIDTH], forcelimited=True,
                                forcerange=[-70.0, 70.0])
    gripper.gaintype = mujoco.mjtGain.mjGAIN_FIXED
    gripper.gainprm[0] = GRIPPER_KP
    gripper.biastype = mujoco.mjtBias.mjBIAS_AFFINE
    gripper.biasprm[:3] = [0.0, -GRIPPER_KP, -GRIPPER_KV]


#: What a task scene adds to the lab (the Panda, the table, the boxes, the drill and the pusher): a
#: function that adds its bodies to the spec, e.g. :func:`sim_bridge.peg_in_hole.add_peg_in_hole`.
SceneTask = Callable[[mujoco.MjSpec], None]


def world_geom(body: mujoco.MjsBody, **kwargs) -> mujoco.MjsGeom:
    """A geom of the world (table, objects): it touches the robot and other world geoms."""
    geom = body.add_geom(**kwargs)
    geom.contype, geom.conaffinity = _WORLD_CONTYPE, _WORLD_CONAFFINITY
    return geom


def _add_environment(spec: mujoco.MjSpec) -> None:
    world = spec.worldbody
    spec.add_texture(name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                     rgb1=[0.55, 0.62, 0.70], rgb2=[0.12, 0.14, 0.18], width=256, height=256)
    spec.add_texture(name="floor_tex", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER,
                     rgb1=[0.30, 0.32, 0.36], rgb2=[0.24, 0.26, 0.30], width=256, height=256)
    spec.add_material(name="floor_mat", textures=["", "floor_tex"], texrepeat=[6, 6], reflectance=0.05)
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.1], pos=[0, 0, -0.75],
                   material="floor_mat", contype=0, conaffinity=0)
    world_geom(world, name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.65, 0.85, 0.02],
               pos=[0.35, 0.0, TABLE_TOP - 0.02], rgba=[0.72, 0.58, 0.42, 1.0], friction=_OBJECT_FRICTION)
    for sx in (-0.25, 0.95):
        for sy in (-0.8, 0.8):
            world.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.03, 0.03, 0.365], pos=[sx, sy, TABLE_TOP - 0.405],
                           rgba=[0.45, 0.36, 0.26, 1.0], contype=0, conaffinity=0)
    for box in BOXES.values():
        _add_box(world, box)
    world.add_light(name="key", pos=[0.5, -0.6, 2.0], dir=[-0.1, 0.3, -1.0], diffuse=[0.7, 0.7, 0.7],
                    castshadow=True)
    world.add_light(name="fill", pos=[-0.5, 0.8, 2.0], dir=[0.4, -0.4, -1.0], diffuse=[0.35, 0.35, 0.35],
                    castshadow=False)


def _add_box(world: mujoco.MjsBody, box: BoxSpec) -> None:
    body = world.add_body(name=f"box_{box.name}", pos=[box.center[0], box.center[1], TABLE_TOP])
    outer = box.inner_half + box.wall_thickness
    color = [0.25, 0.45, 0.75, 1.0] if box.name == "T1" else [0.30, 0.62, 0.38, 1.0]
    half_t, half_h = box.wall_thickness / 2, box.wall_height / 2
    walls = {"x+": ([half_t, outer, half_h], [box.inner_half + half_t, 0, half_h]),
             "x-": ([half_t, outer, half_h], [-box.inner_half - half_t, 0, half_h]),
             "y+": ([outer, half_t, half_h], [0, box.inner_half + half_t, half_h]),
             "y-": ([outer, half_t, half_h], [0, -box.inner_half - half_t, half_h]),
             "floor": ([box.inner_half, box.inner_half, box.floor_thickness / 2], [0, 0, box.floor_thickness / 2])}
    for name, (size, pos) in walls.items():
        world_geom(body, name=f"box_{box.name}_{name}", type=mujoco.mjtGeom.mjGEOM_BOX, size=size, pos=pos,
                   rgba=color, friction=_OBJECT_FRICTION)


def _add_drill(spec: mujoco.MjSpec) -> None:
    body = spec.worldbody.add_body(name="drill", pos=[0.5, -0.3, TABLE_TOP])
    body.add_freejoint(name="drill_free")
    colors = {"drill_base": [0.1, 0.1, 0.1, 1], "drill_chuck": [0.25, 0.25, 0.25, 1]}
    for part in DRILL_PARTS:
        world_geom(body, name=part.name, type=mujoco.mjtGeom.mjGEOM_BOX, size=list(part.half_size),
                   pos=list(part.center), mass=part.mass, rgba=colors.get(part.name, [0.85, 0.45, 0.08, 1]),
                   friction=_OBJECT_FRICTION, condim=4)


def _add_pusher(spec: mujoco.MjSpec) -> None:
    body = spec.worldbody.add_body(name="pusher", mocap=True, pos=list(PUSHER_PARK))
    world_geom(body, name="pusher_paddle", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(PUSHER_HALF_SIZE),
               rgba=[0.55, 0.55, 0.6, 1], friction=(0.3, 0.005, 0.0001), priority=1)
    body.add_geom(name="pusher_arm", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.015, 0, 0],
                  fromto=[0.02, 0, 0.01, 0.25, 0, 0.30], rgba=[0.55, 0.55, 0.6, 1], contype=0, conaffinity=0)


@lru_cache(maxsize=4)
def _scene_spec(timestep: float, task: SceneTask | None) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_string(_urdf_text())
    spec.modelname = "kp_promp_scene"
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 10.0  # stiffer friction relative to normal forces: grasps do not creep
    spec.visual.global_.offwidth, spec.visual.global_.offheight = 1280, 960
    spec.visual.quality.shadowsize = 2048
    _configure_robot(spec)
    _add_actuators(spec)
    _add_environment(spec)
    _add_drill(spec)
    _add_pusher(spec)
    if task is not None:
        task(spec)
    return spec


def build_model(timestep: float = 0.001, task: SceneTask | None = None) -> mujoco.MjModel:
    """Compile the scene with the physics ``timestep`` (s); each call returns a new model.

    ``task`` adds a task's bodies to the lab (None: the drill scene alone, whose model it leaves
    exactly as it is).

    The model does not depend on the scenario: the drill's pose, the pusher and the arm's
    configuration are set on the data at reset. It is compiled from the spec directly
    (an XML round trip would round the URDF's frames to a few digits).
    """
    if not (np.isfinite(timestep) and 1e-5 <= timestep <= 0.01):
        raise ValueError(f"timestep: expected 1e-5..0.01 s, got {timestep}")
    return _scene_spec(float(timestep), task).compile()
