"""The plate-pushing task (paper section V-D2): keep a plate at the table's centre with local pushes.

The scene is the lab of :mod:`sim_bridge.model` with a plate added by :func:`add_plate` (the drill
parked at the table's far corner, as in :mod:`sim_bridge.peg_in_hole`). The plate is a ceramic
dinner plate as a disc: 200 mm across, 15 mm high, 0.45 kg, friction 0.3 on the table. Its
centre's x, y in ``panda_link0`` is the task context ``s`` (eq. 4-5): the key positions move
with it.

The skill (:func:`teaching_plan`) pushes the plate from where it is to :data:`CENTRE`, the middle
of the robot's workspace on the table, along the plate-to-centre direction: from :data:`HOME` above
the centre, above a point behind the plate, down behind it, push (the closed fingers' front along the
push), retract up, back home. Above and behind the plate and the push's end are stops (``insert_here``
three times), so that the descent and the push are straight rest-to-rest segments. The demonstrations
(:data:`DEMO_SECTORS`) come in four sectors around the centre, one mixture component each
(:data:`PLATE_COMPONENTS`, section III-B: the context chooses it): plates on the near side (pushed
towards ``+y``, where the drags put them), on either side in x (pushed towards ``-x`` or ``+x``,
where a nudge across the push leaves them) and on the far side (pushed towards ``-y``, where a push
that overshoots or a nudge sends them past the centre). Within a sector the push direction turns by
at most about 80 degrees, which eq. 5 (linear in the context) follows; the four together cover the
directions a plate around the centre needs. Scenarios ``plate1``.. are the demonstrations'
plate positions, sector by sector. A disturbance (:meth:`PlatePushingScene.drag`) drags the plate
elsewhere by a force on it, as a hand pulling it away; the sim node asks for one on
``sim/plate_pushing/drag`` (:mod:`sim_bridge.node`), for :data:`DRAG_DURATION` s.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import lru_cache

import mujoco
import numpy as np
from numpy.typing import NDArray

from kp_promp.demonstration import Demonstration
from kp_promp.robot import READY_CONFIGURATION, PandaModel
from kp_promp.transforms import Pose
from sim_bridge.control import solve_ik
from sim_bridge.model import build_model, world_geom
from sim_bridge.scenarios import TABLE_TOP, Scenario
from sim_bridge.sim import PandaScene, SimState
from sim_bridge.teacher import HandTeacher, TeachingStyle, Waypoint, teach_in_scene

__all__ = ["CENTRE", "CONTEXT_NAMES", "DEMO_SECTORS", "DRAG_DURATION", "HOME", "MAX_DRAG_REACH", "PLATE_COMPONENTS",
           "PLATE_HEIGHT", "PLATE_MASS", "PLATE_RADIUS", "PLATE_SCENARIO_NAMES", "PLATE_STYLE",
           "PlatePushingScene", "PlateScenario", "add_plate", "hand_yaw", "make_plate_scenario", "teach",
           "teaching_plan"]

PLATE_RADIUS = 0.100
PLATE_HEIGHT = 0.015
PLATE_MASS = 0.45
_PLATE_FRICTION = (0.3, 0.005, 0.0001)
#: The task context's components (:mod:`kp_promp.context`): the plate's x, y in panda_link0.
CONTEXT_NAMES = ("plate.x", "plate.y")
#: Where the skill pushes the plate's centre to (x, y in panda_link0, m).
CENTRE = (0.55, 0.0)
#: TCP height (m) while pushing: the fingertips, 9 mm below the TCP, 5 mm above the table (the plate's
#: edge is 0-15 mm). At 16 mm (the tips at mid-height) the stretched arm of a push towards -x lifted the
#: hand by 7 mm and the fingers rode over the plate's edge; at 12 mm the pushes went 2-3 cm past.
_PUSH_HEIGHT = TABLE_TOP + 0.014
_ABOVE = 0.10
#: Closed fingers' front: half their depth along the push (m).
_FINGER_FRONT = 0.012
#: Sim time (s) a drag asked for on the sim node's ``sim/plate_pushing/drag`` lasts.
DRAG_DURATION = 2.0
#: Farthest (m) from :data:`CENTRE` a drag may pull the plate to: it stays on the table, in reach.
MAX_DRAG_REACH = 0.30
_PARKED_DRILL = Pose.from_xyz_yaw(0.85, 0.72, TABLE_TOP, np.pi)
PLATE_STYLE = TeachingStyle(speed=0.10, placement_noise=0.002, orientation_noise=0.01, settle_tolerance=0.0015,
                            rotational_stiffness=60.0, rotational_damping=3.0, max_torque=6.0)


def _top_down(yaw: float) -> NDArray:
    """The TCP orientation pointing down with the hand's x at ``yaw`` (quaternion x, y, z, w)."""
    return np.array([np.cos(yaw / 2), np.sin(yaw / 2), 0.0, 0.0])


#: Where every demonstration starts and ends (the TCP above the centre, the fingers along +y): a run of
#: the repeating skill then starts where the demonstrations did, so that the start position (which the
#: responsibilities of section III-B and the conditioning on the start both see) neither chooses the
#: component nor moves the key positions. Started from the previous push's retract instead, the
#: responsibilities followed the start, not the plate.
HOME = Pose(np.array([*CENTRE, TABLE_TOP + 0.20]), _top_down(np.pi / 2))


def add_plate(spec: mujoco.MjSpec) -> None:
    """Add the plate (a free disc) to the lab's spec."""
    body = spec.worldbody.add_body(name="plate", pos=[*CENTRE, TABLE_TOP + PLATE_HEIGHT / 2])
    body.add_freejoint(name="plate_free")
    world_geom(body, name="plate", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[PLATE_RADIUS, PLATE_HEIGHT / 2, 0],
               mass=PLATE_MASS, rgba=[0.93, 0.93, 0.88, 1.0], friction=_PLATE_FRICTION)


def push_direction(plate: NDArray) -> NDArray:
    """Unit vector (2,) from the plate's centre ``plate`` (2,) to :data:`CENTRE`."""
    offset = np.asarray(CENTRE) - plate
    return offset / max(float(np.linalg.norm(offset)), 1e-9)


def hand_yaw(direction: NDArray) -> float:
    """The hand's yaw (rad) for a push along ``direction`` (2,, unit): the fingers' front along the push.

    The closed fingers are symmetric under a half turn about the hand's axis, so a push towards -y
    (within 60 degrees of it: the far side's plates) is done with the hand turned by 180 degrees,
    near its home yaw (+90 degrees) instead of 180 degrees from it (joint 7 at its limit). Every other
    push keeps the push direction's own yaw, so that within each sector of :data:`DEMO_SECTORS` the
    yaw turns continuously with the plate (the pushes towards -x and +x 40-105 degrees from home).
    """
    yaw = float(np.arctan2(direction[1], direction[0]))
    return yaw + np.pi if direction[1] < -0.5 else yaw


def teaching_plan(plate: NDArray) -> list[Waypoint]:
    """Waypoints after the start pose (:data:`HOME`) for a plate at ``plate`` (2,): above behind it,
    behind it, pushed to the centre (the three stops), retracted up, back at :data:`HOME`.

    The push is a straight rest-to-rest segment at the push height: passed through on the way up to
    the retract, the push's end made the (C2) reference dip 2 cm below the table between the key behind
    the plate and it (in every push), the fingers pressed on the table and fell behind.
    """
    plate = np.asarray(plate, dtype=float)
    direction = push_direction(plate)
    orientation = _top_down(hand_yaw(direction))
    behind = np.array([*(plate - direction * (PLATE_RADIUS + _FINGER_FRONT + 0.03)), _PUSH_HEIGHT])
    pushed = np.array([*(np.asarray(CENTRE) - direction * (PLATE_RADIUS + _FINGER_FRONT)), _PUSH_HEIGHT])
    return [Waypoint("above_behind", Pose(behind + [0, 0, _ABOVE], orientation), stop=True),
            Waypoint("behind", Pose(behind, orientation), stop=True),
            Waypoint("pushed", Pose(pushed, orientation), stop=True),
            Waypoint("retract", Pose(pushed + [0, 0, _ABOVE], orientation)),
            Waypoint("home", HOME)]


@dataclass(frozen=True, eq=False)
class PlateScenario(Scenario):
    """A :class:`Scenario` with the plate's start ``plate`` (x, y)."""

    plate: tuple[float, float] = CENTRE


def _polar(distance: float, degrees: float) -> tuple[float, float]:
    """The point ``distance`` (m) from :data:`CENTRE` at ``degrees`` from +x (x, y)."""
    angle = np.deg2rad(degrees)
    return (round(float(CENTRE[0] + distance * np.cos(angle)), 3),
            round(float(CENTRE[1] + distance * np.sin(angle)), 3))


#: The demonstrations' plate positions per sector (name -> plates (x, y)), one mixture component each.
#: Near side (pushed towards +y): eight 12-21 cm from the centre (the drags' area) and four 4-8 cm from
#: it, so that the context the live skill goes through while it pushes (the plate nearing the centre)
#: is taught too (eq. 5 is linear in the context: without the near ones the push's end was
#: extrapolated 2-3 cm long). The sides in x (pushed towards -x, +x): 5, 8 and 11 cm from the centre
#: at three angles, tilted towards the near side (where the plates come from); the fingers start 14 cm
#: behind the plate, up to 0.79 m out from the base for the far side. Not (0.11 m, 15 degrees): there
#: the hand turns 105 degrees from home, joint 7 near its limit, and the push missed the centre by 4 cm.
#: The far side (pushed towards -y, the hand turned by 180 degrees: :func:`hand_yaw`): 4, 6.5 and 9 cm
#: from the centre at 50, 90 and 130 degrees, where a push that overshoots or a nudge across it sends
#: the plate past the centre (without them the model extrapolated the other sectors there and pushed a
#: plate 11 cm past the centre away from it). Not farther: behind a plate 12-13 cm off the hand came
#: down on the near wall of the drill's box T2 (y = 0.272, 8 cm high) and stayed 3-7 cm up.
DEMO_SECTORS: dict[str, tuple[tuple[float, float], ...]] = {
    "near": ((0.50, -0.12), (0.55, -0.13), (0.60, -0.12), (0.50, -0.20), (0.55, -0.21), (0.60, -0.20),
             (0.52, -0.16), (0.58, -0.17), (0.53, -0.06), (0.57, -0.06), (0.55, -0.08), (0.55, -0.04)),
    "far_x": tuple(_polar(r, a) for r in (0.05, 0.08, 0.11) for a in (-50.0, -15.0, 15.0) if (r, a) != (0.11, 15.0)),
    "near_x": tuple(_polar(r, a) for r in (0.05, 0.08, 0.11) for a in (230.0, 195.0, 165.0)),
    "far": tuple(_polar(r, a) for r in (0.04, 0.065, 0.09) for a in (50.0, 90.0, 130.0)),
}
#: Mixture components of the plate-pushing model: one per sector of :data:`DEMO_SECTORS`.
PLATE_COMPONENTS = len(DEMO_SECTORS)
_DEMO_PLATES = tuple(xy for plates in DEMO_SECTORS.values() for xy in plates)
PLATE_SCENARIO_NAMES: tuple[str, ...] = tuple(f"plate{k + 1}" for k in range(len(_DEMO_PLATES)))


@lru_cache(maxsize=1)
def _home_configuration() -> NDArray:
    """The joints (7,) at :data:`HOME` (the ready pose's elbow)."""
    return solve_ik(PandaModel(), HOME, READY_CONFIGURATION)


@lru_cache(maxsize=None)
def _preset(name: str) -> PlateScenario:
    k = PLATE_SCENARIO_NAMES.index(name)
    return PlateScenario(name, _PARKED_DRILL, _home_configuration().copy(), "T1", None,
                         f"plate pushing, demonstration plate position {k + 1}", plate=_DEMO_PLATES[k])


def make_plate_scenario(name: str | Scenario, seed: int = 0) -> PlateScenario:
    """The plate-pushing preset ``name`` (one of :data:`PLATE_SCENARIO_NAMES`); a PlateScenario as it is."""
    if isinstance(name, PlateScenario):
        return name
    if name not in PLATE_SCENARIO_NAMES:
        raise ValueError(f"scenario: unknown plate-pushing scenario {name!r}; expected one of "
                         f"{', '.join(PLATE_SCENARIO_NAMES)}")
    return _preset(name)


class PlatePushingScene(PandaScene):
    """The :class:`~sim_bridge.sim.PandaScene` of the plate-pushing task (see the module docstring)."""

    task = "plate_pushing"
    task_objects = ("plate",)

    def __init__(self, scenario: str | Scenario = "plate1", *args, **kwargs):
        super().__init__(make_plate_scenario(scenario), *args, **kwargs)

    def _build_model(self, timestep: float) -> mujoco.MjModel:
        return build_model(timestep, add_plate)

    def _index_model(self) -> None:
        super()._index_model()
        joint = self.model.joint("plate_free")
        self._plate_qpos, self._plate_dof = joint.qposadr[0], joint.dofadr[0]
        self._plate_body = self.model.body("plate").id

    def reset(self, scenario: str | Scenario | None = None, seed: int | None = None) -> SimState:
        return super().reset(None if scenario is None else make_plate_scenario(scenario), seed)

    def _start(self, time: float) -> None:
        super()._start(time)
        self._drag: tuple[NDArray, float] | None = None
        self.set_plate(self.scenario.plate)
        self.gripper(True)  # the skill pushes with the closed fingers

    def set_plate(self, xy) -> None:
        """Put the plate at rest with its centre at ``xy`` (2,)."""
        address = self._plate_qpos
        self.data.qpos[address:address + 7] = [*xy, TABLE_TOP + PLATE_HEIGHT / 2, 1.0, 0.0, 0.0, 0.0]
        self.data.qvel[self._plate_dof:self._plate_dof + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def plate_position(self) -> NDArray:
        """The plate centre's x, y (2,): the task context."""
        return self.data.xpos[self._plate_body][:2].copy()

    def plate_pose(self) -> Pose:
        return Pose(self.data.xpos[self._plate_body].copy(),
                    np.roll(self.data.xquat[self._plate_body], -1))

    def drag(self, target, until: float, stiffness: float = 60.0, max_force: float = 8.0) -> None:
        """Drag the plate towards ``target`` (2,) until sim time ``until``: a force at its centre of
        ``stiffness`` N/m times the distance minus damping, at most ``max_force`` N.

        Raises ValueError (nothing changed) for a target that is not 2 finite values or is farther
        than :data:`MAX_DRAG_REACH` from :data:`CENTRE`.
        """
        target = np.asarray(target, dtype=float)
        if target.shape != (2,) or not np.all(np.isfinite(target)):
            raise ValueError(f"drag target: must be 2 finite values (x, y), got {target.tolist()}")
        if np.linalg.norm(target - CENTRE) > MAX_DRAG_REACH:
            raise ValueError(f"drag reach: the target ({target[0]:.3f}, {target[1]:.3f}) is more than "
                             f"{MAX_DRAG_REACH:g} m from the centre {CENTRE}")
        self._drag = (target, float(until), stiffness, max_force)

    def step(self, torque=None) -> SimState:
        force = np.zeros(6)
        if self._drag is not None:
            target, until, stiffness, limit = self._drag
            if self.time >= until:
                self._drag = None
            else:
                velocity = self.data.qvel[self._plate_dof:self._plate_dof + 2]
                pull = stiffness * (target - self.plate_position()) - 2.0 * np.sqrt(stiffness * PLATE_MASS) * velocity
                size = float(np.linalg.norm(pull))
                force[:2] = pull if size <= limit else pull * (limit / size)
        self.data.xfrc_applied[self._plate_body] = force
        return super().step(torque)

    def task_status(self) -> dict:
        plate = self.plate_position()
        return {"plate": plate.tolist(), "distance": float(np.linalg.norm(plate - CENTRE)),
                "dragged": self._drag is not None}

    def task_poses(self) -> dict[str, Pose]:
        return {"plate": self.plate_pose()}


def teach(scenario: str | Scenario, seed: int, style: TeachingStyle = PLATE_STYLE) -> tuple[Demonstration, float]:
    """One demonstration for the scenario's plate, and the plate's distance from the centre at its end.

    The demonstration's ``context`` is the plate's x, y when teaching started (no frame), named
    :data:`CONTEXT_NAMES` so that the controller reads the same components from ``/plate/pose``.
    """
    scene = PlatePushingScene(scenario, seed=seed)
    start = scene.plate_position()
    result = teach_in_scene(scene, HandTeacher(teaching_plan(start), style, seed=seed))
    demonstration = replace(result.demonstration(), frames={}, context=start, context_names=CONTEXT_NAMES)
    return demonstration, float(np.linalg.norm(scene.plate_position() - CENTRE))
