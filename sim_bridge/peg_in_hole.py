"""The peg-in-hole task (paper section V-D1): a peg in the hand, a tight hole, an obstacle.

The scene is the lab of :mod:`sim_bridge.model` (Panda, table, boxes, pusher) with the task's
bodies added by :func:`add_peg_in_hole`; the drill stands parked at the table's far left corner,
out of reach, so that the sim's interface (``drill/pose``, its status) is the same in every scene.

Geometry (all in ``panda_link0``, m)
------------------------------------
* **Peg**: a steel pin of 20 mm diameter and 100 mm length (0.23 kg) with a full-radius
  (hemispherical) tip, the usual lead-in of an assembly pin. It is **welded to the hand**: a body
  fixed to ``panda_hand_tcp`` along its z axis, the tip :data:`PEG_TIP_IN_TCP` beyond the TCP. A
  friction grasp holds it in the sim too, but the pin would then also turn in the fingers under a
  shove, which the task is not about; the fingers still close on it (they touch it) and its
  weight is not compensated by the sim (a payload, as on the robot: the controller carries it).
* **Hole block**: 80 x 80 x 60 mm on the table at :data:`HOLE_CENTER`, a blind hole
  :data:`HOLE_DEPTH` deep with a 2.5 mm 45 degree chamfer at its mouth (:data:`CHAMFER`, the
  lead-in of a machined hole). The hole's wall is a 24-sided prism (MuJoCo collides convex shapes
  only) whose faces lie at :data:`HOLE_RADIUS` from the axis: the clearance on the diameter is
  0.8 mm at the faces and 0.98 mm at the corners (:func:`diametral_clearance`), within the 1 mm
  of a tight fit. Peg-hole friction 0.3 (dry steel).
* **Obstacle**: a wall 400 mm long, 20 mm thick and 280 mm high between the start area (in front
  of the robot, around the ready pose, on its left) and the hole (on its right): the straight line
  from a start to the hole passes through it; the taught key positions go over it (the peg's tip
  10 cm above its top).

Key positions (:func:`teaching_plan`): the start, one beside the obstacle, one above the hole
(taught twice without moving: a stop, so that the skill rests there and the insertion that
follows is a straight rest-to-rest segment), and the peg inserted to full depth (the teacher
pushes it home). Scenarios ``peg1``..``peg8`` are the demonstrations' start configurations,
``pegtest1``..``pegtest10`` start configurations no demonstration used.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import mujoco
import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from kp_promp.robot import READY_CONFIGURATION
from kp_promp.transforms import Pose
from sim_bridge.geometry import mj_quat
from sim_bridge.model import build_model, world_geom
from sim_bridge.scenarios import TABLE_TOP, TOP_DOWN, Scenario
from sim_bridge.sim import PandaScene, SimState
from kp_promp.demonstration import Demonstration
from sim_bridge.teacher import HandTeacher, TeachingStyle, Waypoint, teach_in_scene

__all__ = ["ABOVE_HOLE", "AROUND_OBSTACLE", "BLOCK_TOP", "CHAMFER", "HOLE_CENTER", "HOLE_DEPTH", "HOLE_RADIUS",
           "HOLE_SIDES", "INSERTED", "INSERTION_TOLERANCE", "OBSTACLE_CENTER", "OBSTACLE_HALF_SIZE",
           "PEG_DEMO_SCENARIOS", "PEG_FRICTION", "PEG_LENGTH", "PEG_MASS", "PEG_RADIUS", "PEG_SCENARIO_NAMES",
           "PEG_STYLE", "PEG_TEST_SCENARIOS", "PEG_TIP_IN_TCP", "PegInHoleScene", "PegStatus", "add_peg_in_hole",
           "diametral_clearance", "make_peg_scenario", "teach", "teaching_plan"]

PEG_RADIUS = 0.010
PEG_LENGTH = 0.100
PEG_MASS = 0.23
#: Distance (m) of the peg's tip beyond the TCP, along the TCP's z axis.
PEG_TIP_IN_TCP = 0.07
#: Sliding friction of the peg on the hole block: dry steel (oiled: about 0.15).
PEG_FRICTION = 0.3
_PEG_FRICTION = (PEG_FRICTION, 0.005, 0.0001)

HOLE_CENTER = (0.56, -0.33)
HOLE_SIDES = 24
#: Distance (m) of the hole's faces from its axis (inscribed radius of the prism).
HOLE_RADIUS = 0.0104
HOLE_DEPTH = 0.030
#: Width (m) of the 45 degree chamfer at the hole's mouth (a lead-in, as machined holes have).
CHAMFER = 0.0025
BLOCK_TOP = TABLE_TOP + 0.060
_BLOCK_HALF = 0.040
_RING_THICKNESS = 0.010
#: Insertion counts as full depth when the tip is at most this far (m) above the hole's bottom.
INSERTION_TOLERANCE = 0.002

OBSTACLE_CENTER = (0.50, -0.13)
OBSTACLE_HALF_SIZE = (0.200, 0.010, 0.140)

#: TCP poses of the plan: beside the obstacle, above the hole (tip 40 mm over the block), inserted.
AROUND_OBSTACLE = Pose(np.array([0.54, -0.12, 0.47]), TOP_DOWN)
ABOVE_HOLE = Pose(np.array([*HOLE_CENTER, BLOCK_TOP + 0.040 + PEG_TIP_IN_TCP]), TOP_DOWN)
INSERTED = Pose(np.array([*HOLE_CENTER, BLOCK_TOP - HOLE_DEPTH + PEG_TIP_IN_TCP]), TOP_DOWN)
#: How far (m) below the hole's bottom the teacher aims when pushing the peg home.
_PUSH_HOME = 0.004
#: Experts teach this task (the paper's): they aim with errors of 2 mm and 0.6 degrees, settle within
#: 1.5 mm, and hold the hand's orientation five times as stiffly as the drill's teachers (with their
#: 12 Nm/rad the arm's friction tilted the peg by 3-6 degrees above the hole: 5 mm at its tip).
PEG_STYLE = TeachingStyle(speed=0.10, placement_noise=0.002, orientation_noise=0.01, settle_tolerance=0.0015,
                          rotational_stiffness=60.0, rotational_damping=3.0, max_torque=6.0)
_PARKED_DRILL = Pose.from_xyz_yaw(0.85, 0.72, TABLE_TOP, np.pi)


def diametral_clearance() -> tuple[float, float]:
    """Clearance (m) on the diameter between the peg and the hole: at the faces, at the corners."""
    corner = HOLE_RADIUS / np.cos(np.pi / HOLE_SIDES)
    return 2.0 * (HOLE_RADIUS - PEG_RADIUS), 2.0 * (corner - PEG_RADIUS)


def add_peg_in_hole(spec: mujoco.MjSpec) -> None:
    """Add the peg (welded to the hand), the hole block and the obstacle to the lab's spec."""
    peg = spec.body("panda_hand_tcp").add_body(name="peg", pos=[0.0, 0.0, PEG_TIP_IN_TCP - PEG_LENGTH / 2])
    world_geom(peg, name="peg", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[PEG_RADIUS, PEG_LENGTH / 2 - PEG_RADIUS, 0],
               mass=PEG_MASS, rgba=[0.72, 0.74, 0.78, 1.0], friction=_PEG_FRICTION, condim=4)
    for side in ("left", "right"):  # the fingers' parent is welded to the peg's: MuJoCo filters them unless paired
        spec.add_pair(geomname1="peg", geomname2=f"panda_{side}finger_pad", condim=4, solref=[0.004, 1.0],
                      friction=[1.2, 1.2, 0.02, 0.0001, 0.0001])
    _add_hole_block(spec.worldbody)
    world_geom(spec.worldbody.add_body(name="obstacle", pos=[*OBSTACLE_CENTER, TABLE_TOP + OBSTACLE_HALF_SIZE[2]]),
               name="obstacle", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(OBSTACLE_HALF_SIZE),
               rgba=[0.80, 0.22, 0.18, 1.0], friction=(0.5, 0.005, 0.0001))


def _add_hole_block(world: mujoco.MjsBody) -> None:
    """A base under the hole, rings of boxes whose inner faces make the hole and its chamfer, four outer walls."""
    body = world.add_body(name="hole_block", pos=[*HOLE_CENTER, TABLE_TOP])
    bottom = BLOCK_TOP - HOLE_DEPTH - TABLE_TOP
    block = {"type": mujoco.mjtGeom.mjGEOM_BOX, "rgba": [0.35, 0.38, 0.42, 1.0], "friction": _PEG_FRICTION}
    world_geom(body, **block, name="hole_base", size=[_BLOCK_HALF, _BLOCK_HALF, bottom / 2], pos=[0, 0, bottom / 2])
    wall = HOLE_DEPTH - CHAMFER
    # the hole's wall below the chamfer, a ring around the chamfer, and the chamfer's 45 degree faces
    _ring(body, block, "hole_wall", HOLE_RADIUS, _RING_THICKNESS, bottom, wall)
    _ring(body, block, "hole_rim", HOLE_RADIUS + CHAMFER, _RING_THICKNESS - CHAMFER, bottom + wall, CHAMFER)
    half_t = 0.0015
    half_slope = CHAMFER / np.sqrt(2.0)
    for k, angle in enumerate(2 * np.pi * np.arange(HOLE_SIDES) / HOLE_SIDES):
        # the box's x axis is the face's normal into the material (outwards and down), its z axis up the
        # slope: turned about z to the face's direction, then tilted about the face's own y (intrinsic "ZY")
        radius = HOLE_RADIUS + CHAMFER / 2 + half_t / np.sqrt(2.0)
        height = BLOCK_TOP - TABLE_TOP - CHAMFER / 2 - half_t / np.sqrt(2.0)
        turn = Rotation.from_euler("ZY", [angle, np.pi / 4])
        half_w = (HOLE_RADIUS + CHAMFER) * np.tan(np.pi / HOLE_SIDES) * 1.05
        world_geom(body, **block, name=f"hole_chamfer{k}", size=[half_t, half_w, half_slope],
                   pos=[radius * np.cos(angle), radius * np.sin(angle), height], quat=mj_quat(turn.as_quat()))
    inner = HOLE_RADIUS + CHAMFER + 0.001  # beyond the chamfer, inside the rings (no gap at the diagonals)
    half_x, half_h = (_BLOCK_HALF - inner) / 2, HOLE_DEPTH / 2
    for name, size, pos in (("x+", [half_x, _BLOCK_HALF, half_h], [inner + half_x, 0, bottom + half_h]),
                            ("x-", [half_x, _BLOCK_HALF, half_h], [-inner - half_x, 0, bottom + half_h]),
                            ("y+", [inner, half_x, half_h], [0, inner + half_x, bottom + half_h]),
                            ("y-", [inner, half_x, half_h], [0, -inner - half_x, bottom + half_h])):
        world_geom(body, **block, name=f"hole_side{name}", size=size, pos=pos)


def _ring(body: mujoco.MjsBody, block: dict, name: str, radius: float, thickness: float, bottom: float,
          height: float) -> None:
    """:data:`HOLE_SIDES` boxes whose inner faces are the sides of a prism of inscribed ``radius``."""
    half_t, half_h = thickness / 2, height / 2
    half_w = (radius + thickness) * np.tan(np.pi / HOLE_SIDES) * 1.05  # neighbours overlap
    for k, angle in enumerate(2 * np.pi * np.arange(HOLE_SIDES) / HOLE_SIDES):
        world_geom(body, **block, name=f"{name}{k}", size=[half_t, half_w, half_h],
                   pos=[(radius + half_t) * np.cos(angle), (radius + half_t) * np.sin(angle), bottom + half_h],
                   quat=[np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])


def teaching_plan() -> list[Waypoint]:
    """Waypoints after the start pose: beside the obstacle, above the hole (a stop), inserted."""
    home = INSERTED.translated([0.0, 0.0, -_PUSH_HOME])
    return [Waypoint("around_obstacle", AROUND_OBSTACLE), Waypoint("above_hole", ABOVE_HOLE, stop=True),
            Waypoint("inserted", home)]


def _start_configurations(seed: int, count: int) -> tuple[NDArray, ...]:
    """``count`` start configurations (7,) around the ready pose, drawn from ``seed``."""
    rng = np.random.default_rng(seed)
    spread = np.array([0.25, 0.20, 0.20, 0.25, 0.20, 0.20, 0.40])
    offset = np.array([0.15, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # turned to the left, away from the obstacle
    return tuple(READY_CONFIGURATION + offset + rng.uniform(-1.0, 1.0, 7) * spread for _ in range(count))


def _scenarios(prefix: str, configurations: tuple[NDArray, ...], what: str) -> tuple[Scenario, ...]:
    return tuple(Scenario(f"{prefix}{k + 1}", _PARKED_DRILL, q, "T1", None, f"peg-in-hole, {what} start {k + 1}")
                 for k, q in enumerate(configurations))


PEG_DEMO_SCENARIOS = _scenarios("peg", _start_configurations(13, 8), "demonstration")
PEG_TEST_SCENARIOS = _scenarios("pegtest", _start_configurations(1013, 10), "unseen")
_PRESETS = {s.name: s for s in (*PEG_DEMO_SCENARIOS, *PEG_TEST_SCENARIOS)}
PEG_SCENARIO_NAMES: tuple[str, ...] = tuple(_PRESETS)


def make_peg_scenario(name: str | Scenario, seed: int = 0) -> Scenario:
    """The peg-in-hole preset ``name`` (one of :data:`PEG_SCENARIO_NAMES`); a Scenario as it is."""
    if isinstance(name, Scenario):
        return name
    if name not in _PRESETS:
        raise ValueError(f"scenario: unknown peg-in-hole scenario {name!r}; expected one of "
                         f"{', '.join(PEG_SCENARIO_NAMES)}")
    return _PRESETS[name]


@dataclass(frozen=True)
class PegStatus:
    """Where the peg is, for scoring an insertion.

    Attributes
    ----------
    tip : ndarray (3,)
        Position of the peg's tip.
    depth : float
        How far the tip is below the block's top (m; negative above it).
    lateral_error : float
        Distance (m) of the tip from the hole's axis, horizontally.
    inserted : bool
        In the hole to full depth: the tip within :data:`INSERTION_TOLERANCE` of the bottom and
        within the hole's radius of its axis.
    touching_obstacle, arm_touching_obstacle : bool
        The peg, or any robot link, in contact with the obstacle now.
    obstacle_contacts, arm_obstacle_contacts : int
        Steps since the last reset in which the peg (or the arm) touched the obstacle.
    """

    tip: NDArray
    depth: float
    lateral_error: float
    inserted: bool
    touching_obstacle: bool
    arm_touching_obstacle: bool
    obstacle_contacts: int
    arm_obstacle_contacts: int

    def to_dict(self) -> dict:
        return {"tip": self.tip.tolist(), "depth": self.depth, "lateral_error": self.lateral_error,
                "inserted": self.inserted, "touching_obstacle": self.touching_obstacle,
                "arm_touching_obstacle": self.arm_touching_obstacle, "obstacle_contacts": self.obstacle_contacts,
                "arm_obstacle_contacts": self.arm_obstacle_contacts}


class PegInHoleScene(PandaScene):
    """The :class:`~sim_bridge.sim.PandaScene` of the peg-in-hole task (see the module docstring).

    Takes the same arguments; ``scenario`` is one of :data:`PEG_SCENARIO_NAMES` (or a Scenario),
    ``peg_friction`` the sliding friction between the peg and the block. The hand starts closed on
    the peg. :meth:`peg_status` scores an insertion; contacts with the obstacle are counted at every
    step.
    """

    task = "peg_in_hole"

    def __init__(self, scenario: str | Scenario = "peg1", *args, peg_friction: float = PEG_FRICTION, **kwargs):
        if not (np.isfinite(peg_friction) and 0.0 <= peg_friction <= 2.0):
            raise ValueError(f"peg_friction: expected 0..2, got {peg_friction!r}")
        super().__init__(make_peg_scenario(scenario), *args, **kwargs)
        model = self.model  # MuJoCo takes the larger of two geoms' frictions: set both sides
        touching = [g for g in range(model.ngeom)
                    if model.geom(g).name == "peg" or model.geom(g).name.startswith("hole_")]
        model.geom_friction[touching, 0] = peg_friction

    def _build_model(self, timestep: float) -> mujoco.MjModel:
        return build_model(timestep, add_peg_in_hole)

    def _index_model(self) -> None:
        super()._index_model()
        model = self.model
        self._peg_geom = model.geom("peg").id
        self._peg_body = model.body("peg").id
        self._obstacle_geom = model.geom("obstacle").id
        robot = {b for b in range(model.nbody) if model.body(b).name.startswith("panda_")}
        self._robot_geoms = frozenset(g for g in range(model.ngeom) if model.geom_bodyid[g] in robot)

    def reset(self, scenario: str | Scenario | None = None, seed: int | None = None) -> SimState:
        scenario = make_peg_scenario(scenario) if scenario is not None else None
        return super().reset(scenario, seed)

    def _start(self, time: float) -> None:
        super()._start(time)
        self._contacts = [0, 0]
        data = self.data
        joints = data.qpos[self._qpos]
        joints[7:] = PEG_RADIUS  # the fingers on the peg, closing on it
        data.qpos[self._qpos] = joints
        self.gripper(True)
        data.ctrl[self._gripper_actuator] = 2 * PEG_RADIUS
        mujoco.mj_forward(self.model, data)

    def step(self, torque=None) -> SimState:
        state = super().step(torque)
        peg, arm = self._obstacle_touch()
        self._contacts[0] += peg
        self._contacts[1] += arm
        return state

    def _obstacle_touch(self) -> tuple[bool, bool]:
        data, obstacle = self.data, self._obstacle_geom
        peg = arm = False
        for geom1, geom2 in zip(data.contact.geom1[:data.ncon], data.contact.geom2[:data.ncon]):
            if obstacle not in (geom1, geom2):
                continue
            other = geom2 if geom1 == obstacle else geom1
            peg |= other == self._peg_geom
            arm |= other in self._robot_geoms
        return peg, arm

    def peg_tip(self) -> NDArray:
        """Position (3,) of the peg's tip."""
        axis = self.data.xmat[self._peg_body].reshape(3, 3)[:, 2]
        return self.data.xpos[self._peg_body] + 0.5 * PEG_LENGTH * axis

    def peg_status(self) -> PegStatus:
        tip = self.peg_tip()
        depth = float(BLOCK_TOP - tip[2])
        lateral = float(np.hypot(tip[0] - HOLE_CENTER[0], tip[1] - HOLE_CENTER[1]))
        peg, arm = self._obstacle_touch()
        inserted = depth >= HOLE_DEPTH - INSERTION_TOLERANCE and lateral < HOLE_RADIUS
        return PegStatus(tip, depth, lateral, bool(inserted), peg, arm, *self._contacts)

    def task_status(self) -> dict:
        """The peg's status as JSON data (the sim node publishes it on ``sim/peg_in_hole/status``)."""
        return self.peg_status().to_dict()


def teach(scenario: str | Scenario, seed: int, style: TeachingStyle = PEG_STYLE) -> tuple[Demonstration, PegStatus]:
    """One demonstration taught by the scripted teacher in the physics, and the peg's status at its end.

    The demonstration has no frame and no context (the task's world is fixed): the key positions,
    the start configuration.
    """
    scene = PegInHoleScene(scenario, seed=seed)
    result = teach_in_scene(scene, HandTeacher(teaching_plan(), style, seed=seed))
    return replace(result.demonstration(), frames={}), scene.peg_status()
