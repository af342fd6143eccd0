"""The scene's constants and scenario presets, shared by the sim, the teacher, tests and demo.

Every pose is in ``panda_link0``, the robot base, which is the sim's world frame. The
table top is the plane ``z = 0`` (the robot stands on it); ``+x`` points away from the
robot, ``+y`` to its left. Quaternions are ``x, y, z, w`` as in ROS.

The drill frame
---------------
Origin at the centre of the bottom face of the drill's battery base, so a drill standing
on the table has ``z = 0``; ``x`` along the barrel towards the chuck, ``z`` up along the
handle, ``y = z x x``. The drill is a battery base, a vertical handle and a horizontal
barrel on top (the "body"), 1 kg in all; its centre of mass lies 0.019 m along ``x``
and 0.097 m up, under the grasp point.

The grasp
---------
:data:`GRASP_IN_DRILL` is the pose of ``panda_hand_tcp`` in the drill frame for a top-down
grasp of the barrel right above the centre of mass: the TCP 15 mm below the barrel's top,
the fingers closing along the drill's ``y`` (the barrel is 50 mm wide), the hand's ``z``
pointing down and its ``x`` along the drill's ``x``. A drill at yaw ``psi`` is thus grasped
with the TCP orientation of the "ready" pose turned by ``psi`` about the vertical.
:data:`PREGRASP_IN_DRILL` is the same 0.12 m higher.

Boxes and drop poses
--------------------
Two open boxes T1 and T2 stand on the robot's left (``+y``); the pick locations are on its
right (``-y``), as in the paper's Fig. 4. :data:`ABOVE_BOX_POSES` and :data:`RELEASE_POSES`
are TCP poses (drill yaw 0) that centre the held drill over each box, 0.135 m above the
walls and with the drill's bottom 15 mm below the wall tops.

Scenarios
---------
``demo1``..``demo8`` (the demonstration drill poses), ``test1``..``test5`` (the novel test
poses), ``handover`` (the drill is pushed towards the arm in two pushes with a pause), and
``random`` (a drill pose drawn in the pick area from the seed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from kp_promp.robot import READY_CONFIGURATION
from kp_promp.validation import finite_array
from kp_promp.transforms import Pose
from sim_bridge.geometry import min_jerk

__all__ = ["ABOVE_BOX_POSES", "BOXES", "BoxSpec", "DEMO_SCENARIOS", "DRILL_HEIGHT", "DRILL_MASS",
           "DRILL_PARTS", "DrillPart", "GRASP_IN_DRILL", "HANDOVER_PUSH", "PICK_AREA", "PREGRASP_HEIGHT",
           "PREGRASP_IN_DRILL", "PUSHER_HALF_SIZE", "PUSHER_PARK", "PushPath", "RELEASE_POSES", "SCENARIO_NAMES",
           "START_CONFIGURATIONS", "Scenario", "TABLE_TOP", "TEST_SCENARIOS", "TOP_DOWN", "box_frame_point",
           "make_scenario"]

TABLE_TOP = 0.0
#: TCP orientation of a top-down grasp at yaw 0 (the "ready" pose's): hand z down, x forward.
TOP_DOWN = np.array([1.0, 0.0, 0.0, 0.0])


@dataclass(frozen=True)
class DrillPart:
    """A box of the drill: ``half_size`` (3,) and ``center`` (3,) in the drill frame (m), kg."""

    name: str
    half_size: tuple[float, float, float]
    center: tuple[float, float, float]
    mass: float


DRILL_PARTS: tuple[DrillPart, ...] = (
    DrillPart("drill_base", (0.045, 0.035, 0.020), (0.0, 0.0, 0.020), 0.35),
    DrillPart("drill_handle", (0.020, 0.017, 0.050), (0.0, 0.0, 0.090), 0.25),
    DrillPart("drill_barrel", (0.090, 0.025, 0.030), (0.040, 0.0, 0.170), 0.37),
    DrillPart("drill_chuck", (0.015, 0.012, 0.012), (0.145, 0.0, 0.170), 0.03),
)
DRILL_MASS = sum(part.mass for part in DRILL_PARTS)
DRILL_HEIGHT = max(part.center[2] + part.half_size[2] for part in DRILL_PARTS)

PREGRASP_HEIGHT = 0.12
GRASP_IN_DRILL = Pose(np.array([0.02, 0.0, DRILL_HEIGHT - 0.015]), TOP_DOWN)
PREGRASP_IN_DRILL = Pose(GRASP_IN_DRILL.position + [0.0, 0.0, PREGRASP_HEIGHT], TOP_DOWN)


@dataclass(frozen=True)
class BoxSpec:
    """An open box on the table: centre of its footprint (x, y), inner half width, wall height."""

    name: str
    center: tuple[float, float]
    inner_half: float = 0.12
    wall_height: float = 0.08
    wall_thickness: float = 0.008
    floor_thickness: float = 0.005


BOXES: dict[str, BoxSpec] = {"T1": BoxSpec("T1", (0.30, 0.45)), "T2": BoxSpec("T2", (0.60, 0.40))}


def _drop_pose(box: BoxSpec, drill_bottom_height: float) -> Pose:
    # TCP above the box so that the held drill's footprint along its x (the long side) is centred
    front = max(part.center[0] + part.half_size[0] for part in DRILL_PARTS)
    back = min(part.center[0] - part.half_size[0] for part in DRILL_PARTS)
    footprint_center = 0.5 * (front + back) - GRASP_IN_DRILL.position[0]
    return Pose(np.array([box.center[0] - footprint_center, box.center[1],
                          TABLE_TOP + drill_bottom_height + GRASP_IN_DRILL.position[2]]), TOP_DOWN)


ABOVE_BOX_POSES: dict[str, Pose] = {name: _drop_pose(box, box.wall_height + 0.135) for name, box in BOXES.items()}
RELEASE_POSES: dict[str, Pose] = {name: _drop_pose(box, box.wall_height - 0.015) for name, box in BOXES.items()}

#: Start configurations of the arm (7,), one per demonstration scenario in turn.
START_CONFIGURATIONS: tuple[NDArray, ...] = (
    READY_CONFIGURATION,
    np.array([0.30, -0.60, 0.00, -2.20, 0.00, 1.60, 1.085]),
    np.array([-0.30, -0.90, 0.00, -2.50, 0.00, 1.60, 0.485]),
    np.array([0.00, -0.50, 0.20, -2.00, -0.10, 1.50, 0.785]),
)

#: The pick area on the robot's right: x range, y range (m), yaw range (rad).
PICK_AREA = {"x": (0.36, 0.64), "y": (-0.48, -0.20), "yaw": (np.deg2rad(-50.0), np.deg2rad(60.0))}

#: Drill poses (x, y, yaw in degrees) of the 8 demonstrations and of the 5 tests (Fig. 4 layout).
_DEMO_POSES = ((0.42, -0.22, 0.0), (0.55, -0.25, 35.0), (0.62, -0.38, -20.0), (0.48, -0.36, 60.0),
               (0.38, -0.44, -45.0), (0.52, -0.48, 15.0), (0.64, -0.22, -50.0), (0.36, -0.32, 25.0))
_TEST_POSES = ((0.50, -0.30, 10.0), (0.60, -0.30, -35.0), (0.44, -0.42, 40.0), (0.40, -0.28, -15.0),
               (0.56, -0.44, 50.0))


@dataclass(frozen=True, eq=False)
class PushPath:
    """A scripted path of the pusher: waypoint ``times`` (K,) in s and ``positions`` (K, 3) in m.

    Between waypoints the pusher moves along a straight line with a minimum-jerk profile
    (rest to rest), so equal consecutive waypoints make a pause; it rests at the first
    waypoint before ``times[0]`` and at the last one after ``times[-1]``.
    """

    times: NDArray
    positions: NDArray

    def __post_init__(self) -> None:
        times = finite_array(self.times, "times", ndim=1)
        positions = finite_array(self.positions, "positions", shape=(len(times), 3))
        if len(times) < 1 or np.any(np.diff(times) <= 0.0):
            raise ValueError("times: need at least one waypoint and strictly increasing times")
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "positions", positions)

    def position(self, t: float) -> NDArray:
        """Pusher position (3,) at time ``t`` (s)."""
        k = int(np.searchsorted(self.times, t, side="right"))
        if k == 0:
            return self.positions[0].copy()
        if k == len(self.times):
            return self.positions[-1].copy()
        blend = min_jerk((t - self.times[k - 1]) / (self.times[k] - self.times[k - 1]))
        return self.positions[k - 1] + blend * (self.positions[k] - self.positions[k - 1])


#: The pusher's paddle: half sizes (3,) of the box that touches the drill's base.
PUSHER_HALF_SIZE = (0.010, 0.070, 0.015)
_HANDOVER_DRILL = Pose.from_xyz_yaw(0.70, -0.26, TABLE_TOP, 0.0)
# the paddle starts 5 mm behind the front face of the drill's base and pushes along -x
_PADDLE_START = np.array([_HANDOVER_DRILL.position[0] + DRILL_PARTS[0].half_size[0] + PUSHER_HALF_SIZE[0] + 0.005,
                          _HANDOVER_DRILL.position[1], TABLE_TOP + 0.005 + PUSHER_HALF_SIZE[2]])
#: Two pushes (0.12 m in 1.2 s, a 1 s pause, 0.10 m in 1 s), then the pusher backs off by 8 cm.
HANDOVER_PUSH = PushPath(np.array([0.5, 1.7, 2.7, 3.7, 4.5]),
                         _PADDLE_START + np.outer([0.0, -0.12, -0.12, -0.22, -0.14], [1.0, 0.0, 0.0]))
#: Where the pusher waits when a scenario does not use it: off the table's far end.
PUSHER_PARK = np.array([1.2, 0.0, TABLE_TOP + 0.2])


@dataclass(frozen=True, eq=False)
class Scenario:
    """A preset: the drill's pose, the arm's start configuration (7,), the target box, a push."""

    name: str
    drill: Pose
    start_configuration: NDArray
    box: str
    push: PushPath | None = None
    description: str = ""


def _static(name: str, pose: tuple[float, float, float], index: int, description: str) -> Scenario:
    x, y, yaw = pose
    return Scenario(name, Pose.from_xyz_yaw(x, y, TABLE_TOP, np.deg2rad(yaw)),
                    START_CONFIGURATIONS[index % len(START_CONFIGURATIONS)].copy(),
                    "T1" if index % 2 == 0 else "T2", None, description)


DEMO_SCENARIOS: tuple[Scenario, ...] = tuple(
    _static(f"demo{i + 1}", pose, i, f"demonstration drill pose {i + 1}") for i, pose in enumerate(_DEMO_POSES))
TEST_SCENARIOS: tuple[Scenario, ...] = tuple(
    _static(f"test{i + 1}", pose, i, f"novel test drill pose {i + 1}") for i, pose in enumerate(_TEST_POSES))
_HANDOVER = Scenario("handover", _HANDOVER_DRILL, READY_CONFIGURATION.copy(), "T1", HANDOVER_PUSH,
                     "the drill is pushed towards the arm in two pushes with a 1 s pause")
_PRESETS: dict[str, Scenario] = {s.name: s for s in (*DEMO_SCENARIOS, *TEST_SCENARIOS, _HANDOVER)}
SCENARIO_NAMES: tuple[str, ...] = (*_PRESETS, "random")


def _random_scenario(seed: int) -> Scenario:
    rng = np.random.default_rng(seed)
    x, y, yaw = (rng.uniform(*PICK_AREA[key]) for key in ("x", "y", "yaw"))
    index = int(rng.integers(len(START_CONFIGURATIONS)))
    return Scenario("random", Pose.from_xyz_yaw(x, y, TABLE_TOP, yaw), START_CONFIGURATIONS[index].copy(),
                    str(rng.choice(sorted(BOXES))), None, f"drill pose drawn in the pick area (seed {seed})")


def make_scenario(name: str | Scenario, seed: int = 0) -> Scenario:
    """The scenario called ``name`` (one of :data:`SCENARIO_NAMES`); ``seed`` draws ``random``.

    A :class:`Scenario` is returned as it is, so callers can pass their own.
    """
    if isinstance(name, Scenario):
        return name
    if name == "random":
        return _random_scenario(seed)
    if name not in _PRESETS:
        raise ValueError(f"scenario: unknown {name!r}; expected one of {', '.join(SCENARIO_NAMES)}")
    return _PRESETS[name]


def box_frame_point(box: BoxSpec, point: ArrayLike) -> NDArray:
    """``point`` (3,) relative to the centre of the box's floor top (boxes are axis aligned)."""
    return np.asarray(point, dtype=float) - [box.center[0], box.center[1], TABLE_TOP + box.floor_thickness]
