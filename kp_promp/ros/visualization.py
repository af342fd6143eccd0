"""Derived channels: what Foxglove (or RViz) needs to draw the robot, the objects and the skill.

Every bag the package records (:mod:`kp_promp.ros.mcap_recorder`, parameter ``derived_channels``,
default on) and the live view (:mod:`kp_promp.ros.viewer`) also carry these channels, derived from
the recorded messages as they arrive (:class:`DerivedChannels`), as ROS 2 messages of their
standard types with ``ros2msg`` schemas. Topics are those of the recorder's namespace ``ns``
(``""`` in the root); ``/tf`` and ``/tf_static`` are global, as tf2 has them:

- ``/tf`` (tf2_msgs/msg/TFMessage; tf2_ros's QoS: reliable, volatile, keep last 100): from
  ``ns/joint_states`` every moving joint of the arm and the fingers (Pinocchio's forward
  kinematics, :func:`kp_promp.robot.link_kinematics`), every ``tf_divider``-th joint state of a
  new header stamp; from ``ns/<frame>/pose`` (``drill/pose``) the frame ``<frame>`` in the pose's
  frame (``panda_link0``).
- ``/tf_static`` (TFMessage, latched: reliable, transient local, keep last 1): the URDF's fixed joints.
- ``ns/robot_description`` (std_msgs/msg/String, latched): the URDF (:func:`robot_description`).
- ``ns/kp_viz/scene`` (visualization_msgs/msg/MarkerArray, latched): the sim's objects of one task
  (:data:`SCENES`, ``scene``): in every one the table and the boxes T1 and T2 (in ``panda_link0``);
  ``drill``: the drill's parts (in the ``drill`` frame); ``peg_in_hole``: the hole block as the
  sim's boxes around its hole, the wall, the peg (a cylinder with hemispherical ends in
  ``panda_hand_tcp``); ``plate_pushing``: the plate (a cylinder in the ``plate`` frame) and, flat
  on the table, the target's success radius. Parts in a frame other than ``panda_link0`` are
  frame-locked.
- ``ns/kp_viz/model`` (MarkerArray, latched): from ``ns/kp_learner/model`` and the frames' poses (and
  for a model with a task context, the context its objects' poses give, e.g. ``plate/pose``),
  the key positions (coloured by gripper state, numbered), their 2-sigma ellipsoids, the mean path
  and its 2-sigma tube (eq. 5: :meth:`kp_promp.model.KPModel.trajectory_distribution`).
- ``ns/kp_viz/key_positions`` (MarkerArray, latched): from ``ns/kp_recorder/key_positions``,
  numbered spheres of the demonstration being taught.
- ``ns/kp_viz/tracking_error`` (geometry_msgs/msg/Vector3Stamped, reliable, keep last 10): from
  ``ns/kp_controller/reference`` and the joint state of the same header stamp, TCP minus
  reference (m), for a plot.

One clock (a decision): a derived message is stamped with the log time of the message it comes
from (the static ones and the markers with the log time they are written at), and logged at that
time. In a bag, the 3D panel then looks every transform up on the clock it plays by, whatever
clock the sources' stamps are on: a recorder on receive times has wall-clock log times and the
sim's sim-time stamps; the demo's recorders (``log_time:=sim``) log at the
stamps, and the sim's clock runs on across its resets, so there the two are one clock. The recorded messages
themselves are kept as they arrived, stamps included (as rosbag2 keeps them). The sources' header
stamps still pair what belongs together (a reference with its joint state; a republished joint
state of a waiting lockstep sim is recognised by its unchanged stamp and not drawn again).

Serialization: ``tf2_msgs`` has no Python wheel, so every derived message is built as plain data
and serialized to CDR from its ros2msg text by mcap_ros2's encoder (one serializer for all of them;
rclpy reads it back field for field, tested), from the schemas rosbag2 writes
(:func:`kp_promp.ros.bag.checked_definition`: the installed interface files, else the committed
``msg_schemas/`` texts, which hold ``tf2_msgs/msg/TFMessage``). Type hashes are those of the
installed type descriptions; TFMessage's (its description is not installed) is computed as rosidl
computes REP-2011 hashes, from the installed description of geometry_msgs/TransformStamped
(:func:`tf_message_type_hash`).

Meshes (a decision): ``package://`` URIs need a ROS package path that Foxglove does not have for a
bag. The bags' ``robot_description`` therefore names the example-robot-data meshes by ``file://``
paths of this install (``meshes="file"``: Foxglove's desktop app on this machine draws the real
Panda), or replaces every mesh by the bounding box of the link's collision mesh (``meshes="box"``:
coarse, but it draws anywhere); ``meshes="package"`` keeps the URDF as it is (the live viewer's
default: it serves the meshes itself, :func:`mesh_file`).

A full ROS 2 install would have ``robot_state_publisher`` publish ``/tf``, ``/tf_static`` and
``robot_description`` live; a recorder there is run with ``derived_channels:=false`` and records
those topics from the graph. Here a topic the sink records already is not derived (the recorded
one wins, with one warning). Bad input is warned about (throttled) and never raises.

In the recorder::

    derived = DerivedChannels(BagSink(writer), logger=node.get_logger())
    ...
    derived.on_message(topic, cdr_bytes, log_time)     # for every message written
"""

from __future__ import annotations

import hashlib
import json
import math
import re
import struct
import time
import xml.etree.ElementTree as ElementTree
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message

from kp_promp import quaternion as quat
from kp_promp.context import context_objects, context_values
from kp_promp.model import KPModel
from kp_promp.robot import BASE_FRAME, PandaModel, link_kinematics, panda_description_dir, panda_urdf_path
from kp_promp.ros.bag import BagWriter, checked_definition, message_class, type_hash
from kp_promp.ros.bag.definitions import DefinitionNotFoundError, _interface_file
from kp_promp.ros.common import LATCHED, RELIABLE
from kp_promp.transforms import Pose

__all__ = ["BagSink", "DerivedChannels", "MESHES", "SCENES", "Scene", "ScenePart", "derived_topics", "encode",
           "mesh_file", "rihs01", "robot_description", "scene_named", "sigma_tube", "tf_message_type_hash"]

TF_MESSAGE = "tf2_msgs/msg/TFMessage"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
STRING = "std_msgs/msg/String"
VECTOR3_STAMPED = "geometry_msgs/msg/Vector3Stamped"

#: tf2_ros's DynamicBroadcasterQoS. Static tf, the description and the markers are latched as tf2_ros's
#: StaticBroadcasterQoS and robot_state_publisher's description are (reliable, transient local, keep last 1).
TF_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)

# the Marker constants of visualization_msgs/msg/Marker
CUBE, SPHERE, CYLINDER, LINE_STRIP, TEXT, TRIANGLE_LIST = 1, 2, 3, 4, 9, 11
DELETEALL = 3
OPEN_COLOR, CLOSED_COLOR = (0.20, 0.75, 0.30, 1.0), (0.85, 0.20, 0.20, 1.0)
#: The ways :func:`robot_description` names the meshes.
MESHES = ("file", "box", "package")


def derived_topics(ns: str = "") -> dict[str, str]:
    """Role -> topic of every channel :class:`DerivedChannels` writes, in namespace ``ns`` (``""`` or ``/a/b``)."""
    return {"tf": "/tf", "tf_static": "/tf_static", "robot_description": f"{ns}/robot_description",
            "scene": f"{ns}/kp_viz/scene", "model": f"{ns}/kp_viz/model",
            "key_positions": f"{ns}/kp_viz/key_positions", "tracking_error": f"{ns}/kp_viz/tracking_error"}


# -- the scenes -----------------------------------------------------------------------------

@dataclass(frozen=True)
class ScenePart:
    """A solid of a scene, drawn as one marker of ``kind`` (CUBE, CYLINDER or SPHERE) in ``frame``.

    ``center`` (m) and ``orientation`` (quaternion x, y, z, w) of the solid in ``frame``;
    ``half_size`` (m): a box's half extents, a cylinder's ``(radius, radius, half height)`` (its
    axis along its z), a sphere's ``(radius,) * 3``; an RGBA colour. ``name`` is the sim's geom it
    draws (test/test_visualization.py checks it against the MuJoCo model), or names a drawing
    that is no geom (the plate's target).
    """

    ns: str
    name: str
    frame: str
    center: tuple[float, float, float]
    half_size: tuple[float, float, float]
    color: tuple[float, float, float, float]
    kind: int = CUBE
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class Scene:
    """What ``kp_viz/scene`` draws of one task: its ``parts``, and the task ``frames`` they need a pose of
    (``<frame>/pose`` becomes that frame's transform; the arm's frames come from the joint states)."""

    parts: tuple[ScenePart, ...]
    frames: tuple[str, ...]


def _box_walls(name: str, center: tuple[float, float], color: tuple[float, ...], inner_half: float = 0.12,
               wall_height: float = 0.08, wall_thickness: float = 0.008,
               floor_thickness: float = 0.005) -> list[ScenePart]:
    outer, half_t, half_h = inner_half + wall_thickness, wall_thickness / 2, wall_height / 2
    x, y = center
    parts = {"x+": ((half_t, outer, half_h), (inner_half + half_t, 0.0, half_h)),
             "x-": ((half_t, outer, half_h), (-inner_half - half_t, 0.0, half_h)),
             "y+": ((outer, half_t, half_h), (0.0, inner_half + half_t, half_h)),
             "y-": ((outer, half_t, half_h), (0.0, -inner_half - half_t, half_h)),
             "floor": ((inner_half, inner_half, floor_thickness / 2), (0.0, 0.0, floor_thickness / 2))}
    return [ScenePart("boxes", f"box_{name}_{part}", BASE_FRAME, (x + dx, y + dy, dz), size, tuple(color))
            for part, (size, (dx, dy, dz)) in parts.items()]


#: The lab every task runs in (sim_bridge/model.py): the table top (at z = 0) and the boxes T1 and T2.
_LAB = (ScenePart("table", "table", BASE_FRAME, (0.35, 0.0, -0.02), (0.65, 0.85, 0.02), (0.72, 0.58, 0.42, 1.0)),
        *_box_walls("T1", (0.30, 0.45), (0.25, 0.45, 0.75, 1.0)),
        *_box_walls("T2", (0.60, 0.40), (0.30, 0.62, 0.38, 1.0)))

_DRILL_COLOR, _DRILL_DARK = (0.85, 0.45, 0.08, 1.0), (0.1, 0.1, 0.1, 1.0)
#: The drill's four parts in the drill frame (sim_bridge/scenarios.py); the pusher, driven by the sim's
#: script, publishes no pose and is not drawn.
_DRILL = (
    ScenePart("drill", "drill_base", "drill", (0.0, 0.0, 0.020), (0.045, 0.035, 0.020), _DRILL_DARK),
    ScenePart("drill", "drill_handle", "drill", (0.0, 0.0, 0.090), (0.020, 0.017, 0.050), _DRILL_COLOR),
    ScenePart("drill", "drill_barrel", "drill", (0.040, 0.0, 0.170), (0.090, 0.025, 0.030), _DRILL_COLOR),
    ScenePart("drill", "drill_chuck", "drill", (0.145, 0.0, 0.170), (0.015, 0.012, 0.012), (0.25, 0.25, 0.25, 1.0)),
)

# peg-in-hole (sim_bridge/peg_in_hole.py)
_HOLE_CENTER, _HOLE_SIDES, _HOLE_RADIUS, _HOLE_DEPTH, _CHAMFER = (0.56, -0.33), 24, 0.0104, 0.030, 0.0025
_BLOCK_TOP, _BLOCK_HALF, _RING_THICKNESS = 0.060, 0.040, 0.010
_BLOCK_COLOR = (0.35, 0.38, 0.42, 1.0)
_PEG_RADIUS, _PEG_LENGTH, _PEG_TIP_IN_TCP = 0.010, 0.100, 0.07


def _z_turn(angle: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2))


def _hole_part(name: str, center: Sequence[float], half_size: Sequence[float],
               orientation: Sequence[float] = (0.0, 0.0, 0.0, 1.0)) -> ScenePart:
    x, y = _HOLE_CENTER
    return ScenePart("hole_block", name, BASE_FRAME, (x + center[0], y + center[1], center[2]),
                     tuple(float(h) for h in half_size), _BLOCK_COLOR, orientation=tuple(float(q) for q in orientation))


def _hole_ring(name: str, radius: float, thickness: float, bottom: float, height: float) -> list[ScenePart]:
    """The boxes whose inner faces are the sides of a prism of inscribed ``radius`` (the sim's ``_ring``)."""
    half_t, half_h = thickness / 2, height / 2
    half_w = (radius + thickness) * math.tan(math.pi / _HOLE_SIDES) * 1.05
    angles = 2 * math.pi * np.arange(_HOLE_SIDES) / _HOLE_SIDES
    at = radius + half_t
    return [_hole_part(f"{name}{k}", (at * math.cos(a), at * math.sin(a), bottom + half_h), (half_t, half_w, half_h),
                       _z_turn(a)) for k, a in enumerate(angles)]


def _hole_block() -> list[ScenePart]:
    """The hole block as the sim builds it: a base under the hole, the hole's wall and rim (rings of boxes
    whose inner faces make the 24-sided hole), the chamfer's 45 degree faces and four outer walls. The
    hole shows as the gap these leave: a blind hole of radius 10.4 mm, 30 mm deep."""
    bottom, wall = _BLOCK_TOP - _HOLE_DEPTH, _HOLE_DEPTH - _CHAMFER
    parts = [_hole_part("hole_base", (0.0, 0.0, bottom / 2), (_BLOCK_HALF, _BLOCK_HALF, bottom / 2)),
             *_hole_ring("hole_wall", _HOLE_RADIUS, _RING_THICKNESS, bottom, wall),
             *_hole_ring("hole_rim", _HOLE_RADIUS + _CHAMFER, _RING_THICKNESS - _CHAMFER, bottom + wall, _CHAMFER)]
    half_t, half_slope = 0.0015, _CHAMFER / math.sqrt(2.0)
    radius = _HOLE_RADIUS + _CHAMFER / 2 + half_t / math.sqrt(2.0)
    height = _BLOCK_TOP - _CHAMFER / 2 - half_t / math.sqrt(2.0)
    half_w = (_HOLE_RADIUS + _CHAMFER) * math.tan(math.pi / _HOLE_SIDES) * 1.05
    tilt = (0.0, math.sin(math.pi / 8), 0.0, math.cos(math.pi / 8))  # 45 degrees about y
    for k, a in enumerate(2 * math.pi * np.arange(_HOLE_SIDES) / _HOLE_SIDES):
        # the sim's Rotation.from_euler("ZY", [a, pi / 4]): turned about z, then tilted about the face's own y
        parts.append(_hole_part(f"hole_chamfer{k}", (radius * math.cos(a), radius * math.sin(a), height),
                                (half_t, half_w, half_slope), quat.multiply(_z_turn(a), tilt)))
    inner = _HOLE_RADIUS + _CHAMFER + 0.001
    half_x, half_h = (_BLOCK_HALF - inner) / 2, _HOLE_DEPTH / 2
    for side, size, center in (("x+", (half_x, _BLOCK_HALF, half_h), (inner + half_x, 0.0, bottom + half_h)),
                               ("x-", (half_x, _BLOCK_HALF, half_h), (-inner - half_x, 0.0, bottom + half_h)),
                               ("y+", (inner, half_x, half_h), (0.0, inner + half_x, bottom + half_h)),
                               ("y-", (inner, half_x, half_h), (0.0, -inner - half_x, bottom + half_h))):
        parts.append(_hole_part(f"hole_side{side}", center, size))
    return parts


_PEG_COLOR = (0.72, 0.74, 0.78, 1.0)
_PEG_HALF = _PEG_LENGTH / 2 - _PEG_RADIUS  # half the length of the capsule's cylinder
_PEG_CENTER = _PEG_TIP_IN_TCP - _PEG_LENGTH / 2  # along the TCP's z
#: The peg welded to the hand (a capsule in the sim: a cylinder and its two hemispherical ends), in the
#: TCP frame, which /tf has from the joint states; the wall between the start area and the hole.
_PEG_IN_HOLE = (
    *_hole_block(),
    ScenePart("obstacle", "obstacle", BASE_FRAME, (0.50, -0.13, 0.140), (0.200, 0.010, 0.140), (0.80, 0.22, 0.18, 1.0)),
    ScenePart("peg", "peg", "panda_hand_tcp", (0.0, 0.0, _PEG_CENTER), (_PEG_RADIUS, _PEG_RADIUS, _PEG_HALF),
              _PEG_COLOR, CYLINDER),
    *(ScenePart("peg", f"peg_{end}", "panda_hand_tcp", (0.0, 0.0, _PEG_CENTER + sign * _PEG_HALF),
                (_PEG_RADIUS,) * 3, _PEG_COLOR, SPHERE) for end, sign in (("tip", 1), ("end", -1))),
)

# plate pushing (sim_bridge/plate_pushing.py, sim_bridge/plate_trials.py)
_PLATE_RADIUS, _PLATE_HEIGHT, _PLATE_CENTRE, _SUCCESS_RADIUS = 0.100, 0.015, (0.55, 0.0), 0.03
_MARK = 0.004  # radius of the centre marks (m)
#: The plate in its frame (translucent: the target under it shows through), a mark at its centre, and
#: flat on the table the target: the success radius around the centre the skill pushes the plate to.
_PLATE_PUSHING = (
    ScenePart("plate", "plate", "plate", (0.0, 0.0, 0.0), (_PLATE_RADIUS, _PLATE_RADIUS, _PLATE_HEIGHT / 2),
              (0.93, 0.93, 0.88, 0.8), CYLINDER),
    ScenePart("plate", "plate_centre", "plate", (0.0, 0.0, _PLATE_HEIGHT / 2 + 0.0005), (_MARK, _MARK, 0.0005),
              (0.2, 0.2, 0.2, 1.0), CYLINDER),
    ScenePart("target", "success_radius", BASE_FRAME, (*_PLATE_CENTRE, 0.0005), (_SUCCESS_RADIUS, _SUCCESS_RADIUS,
                                                                                 0.0005), (0.2, 0.8, 0.3, 0.6),
              CYLINDER),
    ScenePart("target", "target_centre", BASE_FRAME, (*_PLATE_CENTRE, 0.0010), (_MARK, _MARK, 0.0010),
              (0.1, 0.4, 0.15, 1.0), CYLINDER),
)

#: Scene name -> what ``kp_viz/scene`` draws: the sim's tasks (sim_bridge/tasks.py), each in the lab (the
#: table, the boxes T1 and T2). In the peg and plate scenes the sim parks the drill out of reach: not
#: drawn. kp_promp.ros may not import the sim, so the numbers are repeated here; test/test_visualization.py
#: checks every part against the sim's MuJoCo model.
SCENES: dict[str, Scene] = {
    "drill": Scene((*_LAB, *_DRILL), ("drill",)),
    "peg_in_hole": Scene((*_LAB, *_PEG_IN_HOLE), ()),
    "plate_pushing": Scene((*_LAB, *_PLATE_PUSHING), ("plate",)),
}


def scene_named(name: str) -> Scene:
    """The scene called ``name``; ``ValueError`` naming the known ones for any other."""
    if name not in SCENES:
        raise ValueError(f"scene must be one of {', '.join(SCENES)}, not {name!r}")
    return SCENES[name]


# -- messages (plain data, mcap_ros2's CDR encoder) -------------------------------------------

def rihs01(description: Mapping[str, Any]) -> str:
    """The REP-2011 type hash (``RIHS01_<sha256>``) of a type description as rosidl writes it in ``<Type>.json``.

    ``description``: ``{"type_description": {...}, "referenced_type_descriptions": [...]}`` (the
    ``type_description_msg`` of the JSON file). As rosidl_generator_type_description hashes it: the
    fields' default values removed, then compact JSON (``", "`` and ``": "``), keys in their order.
    """
    types = [description["type_description"], *description["referenced_type_descriptions"]]
    stripped = [{**entry, "fields": [{k: v for k, v in field.items() if k != "default_value"}
                                     for field in entry["fields"]]} for entry in types]
    text = json.dumps({"type_description": stripped[0], "referenced_type_descriptions": stripped[1:]},
                      ensure_ascii=True, allow_nan=False, separators=(", ", ": "))
    return "RIHS01_" + hashlib.sha256(text.encode("utf-8")).hexdigest()


UNBOUNDED_SEQUENCE_OF_NESTED = 145  # type_description_interfaces/FieldType: FIELD_TYPE_NESTED_TYPE + 144


@lru_cache(maxsize=1)
def tf_message_type_hash() -> str:
    """REP-2011 hash of tf2_msgs/msg/TFMessage (``TransformStamped[] transforms``), or ``""`` without the
    installed description of geometry_msgs/msg/TransformStamped."""
    try:
        path = _interface_file("geometry_msgs/msg/TransformStamped", ".json")
    except DefinitionNotFoundError:
        return ""
    element = json.loads(path.read_text(encoding="utf-8"))["type_description_msg"]
    field = {"name": "transforms", "type": {"type_id": UNBOUNDED_SEQUENCE_OF_NESTED, "capacity": 0,
                                            "string_capacity": 0,
                                            "nested_type_name": "geometry_msgs/msg/TransformStamped"},
             "default_value": ""}
    referenced = sorted([element["type_description"], *element["referenced_type_descriptions"]],
                        key=lambda entry: entry["type_name"])
    return rihs01({"type_description": {"type_name": TF_MESSAGE, "fields": [field]},
                   "referenced_type_descriptions": referenced})


@lru_cache(maxsize=None)
def _encoder(type_name: str) -> Callable[[Any], bytes]:
    from mcap_ros2._dynamic import serialize_dynamic
    return serialize_dynamic(type_name, checked_definition(type_name).text)[type_name]


def encode(message: Mapping[str, Any], type_name: str) -> bytes:
    """CDR bytes (little endian, with the encapsulation header) of ``message``, plain data of ``type_name``.

    Fields left out take their defaults (zeros, empty strings and sequences).
    """
    return _encoder(type_name)(message)


def _time(ns: int) -> dict:
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nanosec}


def _header(ns: int, frame: str) -> dict:
    return {"stamp": _time(ns), "frame_id": frame}


def _xyz(values: ArrayLike) -> dict:
    x, y, z = (float(v) for v in values)
    return {"x": x, "y": y, "z": z}


def _xyzw(values: ArrayLike) -> dict:
    x, y, z, w = (float(v) for v in values)
    return {"x": x, "y": y, "z": z, "w": w}


def _quaternion_of(rotation: ArrayLike) -> NDArray:
    """A quaternion (x, y, z, w) as it is, or of a rotation matrix (3, 3)."""
    rotation = np.asarray(rotation, dtype=float)
    return quat.from_matrix(rotation) if rotation.shape == (3, 3) else rotation


def _tf_message(transforms: Sequence[tuple[str, str, NDArray, NDArray]], ns: int) -> bytes:
    """TFMessage of ``(parent, child, translation (3,), quaternion (4,) or rotation (3, 3))``, all stamped ``ns``."""
    return encode({"transforms": [{"header": _header(ns, parent), "child_frame_id": child,
                                   "transform": {"translation": _xyz(translation),
                                                 "rotation": _xyzw(_quaternion_of(rotation))}}
                                  for parent, child, translation, rotation in transforms]}, TF_MESSAGE)


def _marker(ns: str, marker_id: int, kind: int, frame: str, stamp: int, *, position=(0.0, 0.0, 0.0),
            orientation=(0.0, 0.0, 0.0, 1.0), scale=(1.0, 1.0, 1.0), color=(1.0, 1.0, 1.0, 1.0),
            points: NDArray | None = None, text: str = "", frame_locked: bool = False, action: int = 0) -> dict:
    r, g, b, a = (float(c) for c in color)
    return {"header": _header(stamp, frame), "ns": ns, "id": marker_id, "type": kind, "action": action,
            "pose": {"position": _xyz(position), "orientation": _xyzw(orientation)}, "scale": _xyz(scale),
            "color": {"r": r, "g": g, "b": b, "a": a}, "frame_locked": frame_locked, "text": text,
            "points": [] if points is None else [{"x": x, "y": y, "z": z}
                                                 for x, y, z in np.asarray(points, float).tolist()]}


def _marker_array(markers: Sequence[dict], stamp: int, frame: str = BASE_FRAME) -> bytes:
    """A MarkerArray that first deletes every earlier marker of the topic (DELETEALL), then adds ``markers``."""
    clear = _marker("", 0, CUBE, frame, stamp, action=DELETEALL)
    return encode({"markers": [clear, *markers]}, MARKER_ARRAY)


# -- geometry -------------------------------------------------------------------------------

def _ellipsoid(covariance: NDArray, sigmas: float) -> tuple[NDArray, NDArray]:
    """Diameters (3,) and orientation (quaternion) of the ``sigmas`` ellipsoid of a 3x3 covariance."""
    values, vectors = np.linalg.eigh(0.5 * (covariance + covariance.T))
    if np.linalg.det(vectors) < 0:
        vectors[:, 2] = -vectors[:, 2]
    return 2.0 * sigmas * np.sqrt(np.clip(values, 0.0, None)), quat.from_matrix(vectors)


def sigma_tube(mean: ArrayLike, covariance: ArrayLike, sigmas: float = 2.0, sides: int = 12) -> NDArray:
    """Triangles (K, 3) of the ``sigmas`` tube around a path: the covariance's ellipse across the path.

    At each sample the ring is ``mean + sigmas * B S u(theta)`` with ``B`` (3, 2) an orthonormal
    basis of the plane normal to the path (carried along the path by parallel transport, so the
    tube does not twist), ``S`` the square root of ``B^T Sigma B`` (the marginal covariance in that
    plane) and ``u`` the unit circle. Where the path rests the last direction of travel is kept.
    Consecutive rings are joined by two triangles per side: ``6 sides (T - 1)`` vertices.
    """
    mean = np.asarray(mean, dtype=float)
    covariance = np.asarray(covariance, dtype=float)
    steps = np.diff(mean, axis=0)
    lengths = np.linalg.norm(steps, axis=1)
    moving = lengths > 1e-9
    tangent = np.tile([0.0, 0.0, 1.0], (len(mean), 1))
    if moving.any():
        # the direction of the next step that moves (the last one for the end): rests keep a direction
        index = np.where(moving, np.arange(len(steps)), len(steps))
        index = np.minimum.accumulate(index[::-1])[::-1]
        index = np.where(index == len(steps), np.flatnonzero(moving)[-1], index)
        tangent[:-1] = steps[index] / lengths[index][:, None]
        tangent[-1] = tangent[-2]
    theta = np.linspace(0.0, 2.0 * np.pi, sides, endpoint=False)
    circle = np.stack([np.cos(theta), np.sin(theta)])  # (2, sides)
    normal = np.cross(tangent[0], [0.0, 0.0, 1.0])
    if np.linalg.norm(normal) < 1e-6:
        normal = np.cross(tangent[0], [1.0, 0.0, 0.0])
    rings = np.empty((len(mean), sides, 3))
    for k, t in enumerate(tangent):
        normal = normal - (normal @ t) * t
        normal /= np.linalg.norm(normal)
        basis = np.stack([normal, np.cross(t, normal)], axis=1)  # (3, 2)
        values, vectors = np.linalg.eigh(basis.T @ covariance[k] @ basis)
        root = vectors @ np.diag(np.sqrt(np.clip(values, 0.0, None))) @ vectors.T
        rings[k] = mean[k] + sigmas * (basis @ root @ circle).T
    a, b = rings[:-1], np.roll(rings[:-1], -1, axis=1)
    c, d = rings[1:], np.roll(rings[1:], -1, axis=1)
    return np.stack([a, b, d, a, d, c], axis=2).reshape(-1, 3)


_PACKAGE_URI = re.compile(r"package://example-robot-data/")


def _stl_bounds(path: Path) -> tuple[NDArray, NDArray]:
    """Minimum and maximum corner of a binary STL's vertices."""
    data = path.read_bytes()
    count = struct.unpack_from("<I", data, 80)[0]
    triangles = np.frombuffer(data, dtype=np.dtype([("normal", "<f4", 3), ("vertices", "<f4", (3, 3)),
                                                    ("attribute", "<u2")]), count=count, offset=84)
    vertices = triangles["vertices"].reshape(-1, 3).astype(float)
    return vertices.min(axis=0), vertices.max(axis=0)


def _rpy_matrix(rpy: Sequence[float]) -> NDArray:
    r, p, y = rpy
    rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    return rz @ ry @ rx


def _meshes_as_boxes(text: str, share: Path) -> str:
    """Every mesh of the URDF replaced by the bounding box of the link's collision mesh (STL)."""
    root = ElementTree.fromstring(text)
    for element in root.iter():
        geometry = element.find("geometry")
        mesh = None if geometry is None else geometry.find("mesh")
        if mesh is None:
            continue
        uri = _PACKAGE_URI.sub("", mesh.get("filename", ""))
        stl = (share / uri).with_suffix(".stl")
        stl = stl.parents[1] / "collision" / stl.name
        low, high = _stl_bounds(stl)
        scale = np.array([float(v) for v in mesh.get("scale", "1 1 1").split()])
        origin = element.find("origin")
        if origin is None:
            origin = ElementTree.SubElement(element, "origin")
        xyz = np.array([float(v) for v in origin.get("xyz", "0 0 0").split()])
        rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
        center = xyz + _rpy_matrix(rpy) @ (scale * (low + high) / 2)
        origin.set("xyz", " ".join(f"{v:.6g}" for v in center))
        origin.set("rpy", " ".join(f"{v:.17g}" for v in rpy))
        geometry.remove(mesh)
        ElementTree.SubElement(geometry, "box", size=" ".join(f"{v:.6g}" for v in np.abs(scale) * (high - low)))
    return ElementTree.tostring(root, encoding="unicode")


def robot_description(meshes: str = "file", urdf: str | None = None) -> str:
    """The robot's URDF as ``/robot_description`` carries it, with meshes Foxglove can load offline.

    Parameters
    ----------
    meshes : {"file", "box", "package"}
        ``file``: the example-robot-data ``package://`` URIs become ``file://`` paths of this
        install; ``box``: every mesh becomes the bounding box of the link's collision mesh (draws
        without any file); ``package``: unchanged.
    urdf : str, optional
        A URDF text; default the bundled Panda's.
    """
    if meshes not in MESHES:
        raise ValueError(f"meshes must be one of {', '.join(MESHES)}, not {meshes!r}")
    text = panda_urdf_path().read_text(encoding="utf-8") if urdf is None else urdf
    share = panda_description_dir().parents[1]  # .../share/example-robot-data: the package's folder
    if meshes == "file":
        return _PACKAGE_URI.sub(lambda _: share.as_uri() + "/", text)
    if meshes == "box":
        return _meshes_as_boxes(text, share)
    return text


def mesh_file(uri: str) -> Path | None:
    """The file of a mesh URI of the description (``file://`` or ``package://example-robot-data/``), if any.

    Only files under the Panda description's folder are served (the viewer's asset handler).
    """
    share = panda_description_dir().parents[1]
    if uri.startswith("package://example-robot-data/"):
        path = share / uri[len("package://example-robot-data/"):]
    elif uri.startswith("file://"):
        from urllib.parse import unquote, urlparse
        path = Path(unquote(urlparse(uri).path))
    else:
        return None
    try:
        path = path.resolve(strict=True)
    except OSError:
        return None
    allowed = panda_description_dir().resolve()
    return path if path.is_file() and allowed in path.parents else None


# -- sinks ----------------------------------------------------------------------------------

class BagSink:
    """Derived channels into a :class:`~kp_promp.ros.bag.BagWriter` (the channels of a bag)."""

    def __init__(self, writer: BagWriter):
        self.writer = writer

    def has(self, topic: str) -> bool:
        return topic in self.writer.topics

    def add(self, topic: str, type_name: str, qos: QoSProfile) -> None:
        topic_type_hash = tf_message_type_hash() if type_name == TF_MESSAGE else type_hash(type_name)
        self.writer.add_topic(topic, type_name, [qos], topic_type_hash)

    def write(self, topic: str, data: bytes, log_time: int) -> None:
        self.writer.write(topic, data, log_time)


class _Throttle:
    """Warnings of one kind at most once per ``period`` s (steady clock)."""

    def __init__(self, logger: Any, period: float = 5.0):
        self.logger, self.period = logger, period
        self._last: dict[str, float] = {}

    def warn(self, kind: str, message: str) -> None:
        now = time.monotonic()
        if self.logger is not None and now - self._last.get(kind, -math.inf) >= self.period:
            self._last[kind] = now
            self.logger.warning(message)


# -- the derived channels ---------------------------------------------------------------------

_CDR_LE = b"\x00\x01"


def _stamp_ns(header: Any) -> int:
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


RECENT = 64  # joint states kept to pair a reference with the joint state of its stamp
#: References kept while their joint state has not come (a recorder that falls behind works off its
#: subscriptions one message each in turn, so 1 kHz joint states lag behind 100 Hz references): 10 s of them.
PENDING = 1000


def _keep_last(items: dict, count: int) -> None:
    """Drop the oldest entries of an insertion-ordered dict beyond ``count``."""
    while len(items) > count:
        del items[next(iter(items))]


def _peek_stamp(data: bytes) -> int | None:
    """The header stamp of a CDR message whose first field is a std_msgs/Header (little endian)."""
    if len(data) < 12 or data[:2] != _CDR_LE:
        return None
    sec, nanosec = struct.unpack_from("<iI", data, 4)
    return sec * 1_000_000_000 + nanosec


class DerivedChannels:
    """Derive the channels of the module docstring from the messages of a bag (or a live view).

    Not thread-safe: feed it from one thread (the recorder's and the viewer's executor).

    Parameters
    ----------
    sink : BagSink or sink
        Where the derived messages go: an object with ``has(topic)``, ``add(topic, type_name, qos)``
        and ``write(topic, data, log_time)`` as :class:`BagSink`'s.
    logger : object with ``warning``, optional
        Where bad input and skipped topics are reported (rclpy or ``logging``), throttled.
    ns : str
        The namespace of the input and output topics (``""``: the root; else ``/name``).
    tf_divider : int
        ``/tf`` of the arm every n-th joint state of a new stamp (1: at the joint-state rate;
        10: 100 Hz of the 1 kHz sim, as the controller's reference).
    frames : sequence of str
        Task frames whose ``ns/<frame>/pose`` becomes a transform to the frame ``<frame>``; the
        scene's frames (:attr:`Scene.frames`) are added to them (:attr:`frames`).
    scene : str
        What ``kp_viz/scene`` draws: a name of :data:`SCENES` (``drill``, ``peg_in_hole``,
        ``plate_pushing``, the sim's tasks); another is a ``ValueError`` naming them.
    meshes : {"file", "box", "package"}
        Mesh URIs of ``robot_description`` (:func:`robot_description`).
    static_period : float
        Seconds of log time after which the static channels are written again, so that a reader
        that starts in the middle of a long bag finds them (0: once).
    model_period, model_distance, model_angle : float
        The model's markers follow the frames' poses: recomputed when a frame moved more than
        ``model_distance`` (m) or ``model_angle`` (rad), at most every ``model_period`` s of log
        time, and frozen while the controller holds the object (``gripper`` ``close`` until the
        next ``started``), as the controller stops using the pose then.
    path_samples, tube_sides : int
        Resolution of the mean path and of the 2-sigma tube.
    """

    def __init__(self, sink: Any, *, logger: Any = None, ns: str = "", tf_divider: int = 10,
                 frames: Sequence[str] = ("drill",), meshes: str = "file", static_period: float = 10.0,
                 model_period: float = 0.5, model_distance: float = 0.01, model_angle: float = 0.05,
                 path_samples: int = 60, tube_sides: int = 12, scene: str = "drill"):
        if tf_divider < 1:
            raise ValueError(f"tf_divider must be >= 1, got {tf_divider}")
        if ns and (not ns.startswith("/") or ns.endswith("/")):
            raise ValueError(f"ns must be empty or /name, got {ns!r}")
        self.scene = scene_named(scene)
        self.sink = sink
        self._log = _Throttle(logger)
        self.tf_divider = int(tf_divider)
        self.topics = derived_topics(ns)
        self._inputs = {f"{ns}/joint_states": self._on_joint_state, f"{ns}/kp_learner/model": self._on_model,
                        f"{ns}/kp_recorder/key_positions": self._on_keys,
                        f"{ns}/kp_controller/reference": self._on_reference,
                        f"{ns}/kp_controller/events": self._on_event}
        #: The task frames it makes transforms of: ``frames`` and the scene's.
        self.frames: tuple[str, ...] = tuple(dict.fromkeys([*frames, *self.scene.frames]))
        self._pose_topics = {f"{ns}/{frame}/pose": frame for frame in self.frames}
        self.description = robot_description(meshes)
        self._joints, self._fixed, self._transforms = link_kinematics()
        self._robot: PandaModel | None = None
        self.static_period = float(static_period)
        self.model_period, self.model_distance, self.model_angle = model_period, model_distance, model_angle
        self.path_samples, self.tube_sides = int(path_samples), int(tube_sides)
        self._added: dict[str, bool] = {}  # topic -> derived (False: the sink records it already)
        self._static_written: int | None = None  # log time of the last static channels
        self._joint_count = 0
        self._last_joint_stamp: int | None = None
        self._recent_states: dict[int, Any] = {}  # header stamp -> joint state (bytes or message), the last 64
        self._pending: dict[int, tuple[Any, int]] = {}  # header stamp -> (reference, its log time), PENDING at most
        self._poses: dict[str, Pose] = {}
        self._model: KPModel | None = None
        self._model_poses: dict[str, Pose] | None = None  # the poses the model markers were computed for
        self._model_time: int | None = None
        self._model_dirty = False
        self._holding = False

    @property
    def inputs(self) -> frozenset[str]:
        """The topics it reads (a recorder records them for it)."""
        return frozenset(self._inputs) | frozenset(self._pose_topics)

    # -- output ------------------------------------------------------------------------------

    def _ready(self, topic: str, type_name: str, qos: QoSProfile) -> bool:
        """Add the topic on first use; False when the sink records it from elsewhere already."""
        derived = self._added.get(topic)
        if derived is None:
            derived = not self.sink.has(topic)
            if derived:
                self.sink.add(topic, type_name, qos)
            elif self._log.logger is not None:
                self._log.logger.warning(f"{topic} is recorded from the graph: not deriving it")
            self._added[topic] = derived
        return derived

    def _write(self, role: str, type_name: str, qos: QoSProfile, build: Callable[[], bytes], log_time: int) -> None:
        topic = self.topics[role]
        if self._ready(topic, type_name, qos):
            self.sink.write(topic, build(), log_time)

    def write_static(self, log_time: int) -> None:
        """Write the static channels (description, fixed joints, scene) now; on_message does at the first message."""
        self._write("robot_description", STRING, LATCHED, lambda: encode({"data": self.description}, STRING),
                    log_time)
        self._write("tf_static", TF_MESSAGE, LATCHED, lambda: _tf_message(self._fixed, log_time), log_time)
        self._write("scene", MARKER_ARRAY, LATCHED, lambda: self._scene_markers(log_time), log_time)
        self._static_written = log_time

    def _scene_markers(self, stamp: int) -> bytes:
        markers = [_marker(part.ns, k, part.kind, part.frame, stamp, position=part.center,
                           orientation=part.orientation, scale=tuple(2 * h for h in part.half_size),
                           color=part.color, frame_locked=part.frame != BASE_FRAME)
                   for k, part in enumerate(self.scene.parts)]
        return _marker_array(markers, stamp)

    # -- input -------------------------------------------------------------------------------

    def on_message(self, topic: str, message: Any, log_time: int) -> None:
        """Take one recorded message (CDR bytes or a ROS message) with its log time (ns).

        Writes what it derives at once, stamped and logged at ``log_time``. Never raises for bad input.
        """
        log_time = int(log_time)
        try:
            if self._static_written is None or (self.static_period > 0
                                                and log_time - self._static_written >= self.static_period * 1e9):
                self.write_static(log_time)
            if topic in self._pose_topics:
                self._on_pose(self._pose_topics[topic], self._decode(message, "geometry_msgs/msg/PoseStamped"),
                              log_time)
            elif topic in self._inputs:
                self._inputs[topic](message, log_time)
        except (ValueError, TypeError, KeyError, IndexError, AttributeError, struct.error) as error:
            self._log.warn(topic, f"derived channels: ignored a message on {topic}: {type(error).__name__}: {error}")

    @staticmethod
    def _decode(message: Any, type_name: str) -> Any:
        """A recorded message from its CDR bytes, by rclpy (the wire's own type support)."""
        if isinstance(message, (bytes, bytearray, memoryview)):
            try:
                return deserialize_message(bytes(message), message_class(type_name))
            except Exception as error:  # rclpy raises RMWError (a RuntimeError) or worse for garbage
                raise ValueError(f"not a {type_name}: {str(error).splitlines()[0][:120]}") from None
        return message

    def _on_joint_state(self, message: Any, log_time: int) -> None:
        raw = isinstance(message, (bytes, bytearray, memoryview))
        stamp = _peek_stamp(bytes(message)) if raw else None
        if stamp is None:
            message = self._decode(message, "sensor_msgs/msg/JointState")
            stamp = _stamp_ns(message.header)
        if stamp == self._last_joint_stamp:
            return  # a republished state (a waiting lockstep sim): nothing moved
        self._last_joint_stamp = stamp
        self._recent_states[stamp] = bytes(message) if raw else message
        _keep_last(self._recent_states, RECENT)
        if stamp in self._pending:  # a reference that came before its joint state
            self._tracking_error(*self._pending.pop(stamp), self._recent_states[stamp])
        self._joint_count += 1
        if (self._joint_count - 1) % self.tf_divider:
            return
        transforms = self._transforms(self._positions(self._decode(message, "sensor_msgs/msg/JointState")))
        if transforms:  # none for joints the description does not have (another robot's)
            self._write("tf", TF_MESSAGE, TF_QOS, lambda: _tf_message(transforms, log_time), log_time)

    @staticmethod
    def _positions(message: Any) -> dict[str, float]:
        names, positions = list(message.name), list(message.position)
        if len(names) != len(positions):
            raise ValueError(f"joint state: {len(names)} names but {len(positions)} positions")
        return dict(zip(names, positions))

    def _on_pose(self, frame: str, message: Any, log_time: int) -> None:
        p, o = message.pose.position, message.pose.orientation
        pose = Pose.create([p.x, p.y, p.z], [o.x, o.y, o.z, o.w], f"{frame}/pose")
        parent = message.header.frame_id or BASE_FRAME
        self._write("tf", TF_MESSAGE, TF_QOS,
                    lambda: _tf_message([(parent, frame, pose.position, pose.orientation)], log_time), log_time)
        if parent == BASE_FRAME:
            self._poses[frame] = pose
            self._update_model(log_time)

    def _on_model(self, message: Any, log_time: int) -> None:
        self._model = KPModel.from_json(self._decode(message, STRING).data, "kp_learner/model")
        self._model_dirty = True
        self._update_model(log_time)

    def _on_event(self, message: Any, log_time: int) -> None:
        event = json.loads(self._decode(message, STRING).data)
        if not isinstance(event, dict):
            raise ValueError("an event is a JSON object")
        if event.get("event") == "gripper" and event.get("action") == "close":
            self._holding = True
        elif event.get("event") == "started":
            self._holding = False
            self._update_model(log_time)

    def _moved(self) -> bool:
        if self._model_poses is None:
            return True
        for frame, pose in self._poses.items():
            before = self._model_poses.get(frame)
            if before is None:
                return True
            angle = 2.0 * math.acos(min(1.0, abs(float(np.dot(pose.orientation, before.orientation)))))
            if np.linalg.norm(pose.position - before.position) > self.model_distance or angle > self.model_angle:
                return True
        return False

    def _update_model(self, log_time: int) -> None:
        model = self._model
        if model is None or (self._holding and not self._model_dirty):
            return
        if not self._model_dirty:
            if self._model_time is not None and log_time - self._model_time < self.model_period * 1e9:
                return
            if not self._moved():
                return
        if any(f != "base" and f not in self._poses for f in model.frames):
            return  # the markers wait for a pose of every frame of the model
        context = None
        if model.context_dim:  # eq. 5 at the context the objects' poses give (the plate's x, y)
            missing = [o for o in context_objects(model.context_names) if o not in self._pose_topics.values()]
            if missing:
                self._log.warn("model_context", f"derived channels: no pose topic of the context object(s) "
                                                f"{', '.join(missing)}: no model markers")
                return
            try:
                context = context_values(model.context_names, self._poses)
            except ValueError:
                return  # the markers wait for a pose of every context object
        poses = {f: self._poses[f] for f in model.frames if f != "base"}
        self._write("model", MARKER_ARRAY, LATCHED, lambda: self._model_markers(model, poses, context, log_time),
                    log_time)
        self._model_poses, self._model_time, self._model_dirty = dict(self._poses), log_time, False

    def _model_markers(self, model: KPModel, poses: Mapping[str, Pose], context: NDArray | None, stamp: int) -> bytes:
        prediction = model.predict(poses, context)
        t = np.linspace(0.0, model.timing.total, self.path_samples)
        mean, covariance = model.trajectory_distribution(t, poses, context)
        markers = [_marker("mean_path", 0, LINE_STRIP, BASE_FRAME, stamp, scale=(0.004, 0, 0),
                           color=(0.1, 0.35, 0.95, 1.0), points=mean),
                   _marker("tube_2sigma", 0, TRIANGLE_LIST, BASE_FRAME, stamp, color=(0.2, 0.5, 1.0, 0.25),
                           points=sigma_tube(mean, covariance, 2.0, self.tube_sides))]
        for n, key in enumerate(prediction["key_positions"]):
            color = CLOSED_COLOR if key["gripper"] == "closed" else OPEN_COLOR
            diameters, orientation = _ellipsoid(np.asarray(key["position_covariance"]), 2.0)
            markers += [
                _marker("key_positions", n, SPHERE, BASE_FRAME, stamp, position=key["position"],
                        scale=(0.02, 0.02, 0.02), color=color),
                _marker("key_ellipsoids_2sigma", n, SPHERE, BASE_FRAME, stamp, position=key["position"],
                        orientation=orientation, scale=np.maximum(diameters, 1e-4), color=color[:3] + (0.3,)),
                _marker("key_labels", n, TEXT, BASE_FRAME, stamp, position=np.add(key["position"], [0, 0, 0.04]),
                        scale=(0, 0, 0.03), color=(1.0, 1.0, 1.0, 1.0), text=f"{n + 1} {key['gripper']}")]
        return _marker_array(markers, stamp)

    def _on_keys(self, message: Any, log_time: int) -> None:
        message = self._decode(message, "geometry_msgs/msg/PoseArray")
        frame = message.header.frame_id or BASE_FRAME
        markers = []
        for n, pose in enumerate(message.poses):
            position = (pose.position.x, pose.position.y, pose.position.z)
            markers += [_marker("taught_keys", n, SPHERE, frame, log_time, position=position, scale=(0.025,) * 3,
                                color=(0.0, 0.8, 0.9, 0.9)),
                        _marker("taught_labels", n, TEXT, frame, log_time, position=np.add(position, [0, 0, 0.04]),
                                scale=(0, 0, 0.03), color=(1.0, 1.0, 1.0, 1.0), text=str(n + 1))]
        self._write("key_positions", MARKER_ARRAY, LATCHED, lambda: _marker_array(markers, log_time, frame),
                    log_time)

    def _on_reference(self, message: Any, log_time: int) -> None:
        message = self._decode(message, "geometry_msgs/msg/PoseStamped")
        stamp = _stamp_ns(message.header)
        state = self._recent_states.get(stamp)
        if state is None:  # its joint state may still be on its way (another subscription): wait for it
            self._pending[stamp] = (message, log_time)
            _keep_last(self._pending, PENDING)
            return
        self._tracking_error(message, log_time, state)

    def _tracking_error(self, message: Any, log_time: int, state: Any) -> None:
        """TCP (forward kinematics of ``state``) minus the reference ``message``, at the reference's log time."""
        if self._robot is None:
            self._robot = PandaModel()
        positions = self._positions(self._decode(state, "sensor_msgs/msg/JointState"))
        tcp, _ = self._robot.forward_kinematics([positions[name] for name in self._robot.names.arm_joints])
        p = message.pose.position
        error = tcp - np.array([p.x, p.y, p.z])
        self._write("tracking_error", VECTOR3_STAMPED, RELIABLE, lambda: encode(
            {"header": _header(log_time, message.header.frame_id or BASE_FRAME), "vector": _xyz(error)},
            VECTOR3_STAMPED), log_time)
