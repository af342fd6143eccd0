"""Derived channels of a bag (kp_promp/ros/visualization.py), read back with the mcap library's own decoder.

The bag is written here through BagWriter and DerivedChannels from real recorded data: the committed
handover bag (1 kHz joint states, camera drill poses, the controller's references and events), the
model learned from the committed teaching bag and a key-position array of that bag, each message
passed as the CDR bytes the recorder receives. Then mcap_ros2's decoder (independent of our writer)
reads /tf, /tf_static, /robot_description and the markers back. Derived messages are stamped and
logged at their source's log time (the module's "one clock").
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ElementTree
from collections import defaultdict
from pathlib import Path
from urllib.parse import urlparse

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2._dynamic import generate_dynamic
from mcap_ros2.decoder import DecoderFactory

import msg_schemas
from kp_promp import quaternion as quat
from kp_promp.model import KPModel
from kp_promp.robot import PandaModel, link_kinematics
from kp_promp.ros import visualization as viz
from kp_promp.ros.bag import BagWriter, bag_summary, qos_profiles_from_yaml, read_raw, type_hash
from kp_promp.transforms import Pose

REPO = Path(__file__).resolve().parents[1]
HANDOVER, TEACHING, MODEL = (REPO / "bags" / name for name in ("handover.mcap", "teaching.mcap", "model.json"))
TCP_CHAIN_TOLERANCE = 1e-9  # m and rad: the hand's pose chained from the tf tree against Pinocchio's


class Warnings:
    def __init__(self):
        self.lines = []

    def warning(self, text):
        self.lines.append(text)


def _copy_topics(writer: BagWriter, bag: Path) -> None:
    for topic, info in bag_summary(bag).topics.items():
        writer.add_topic(topic, info.type_name, qos_profiles_from_yaml(info.offered_qos_profiles), info.type_hash)


@pytest.fixture(scope="module")
def derived_bag(tmp_path_factory):
    """The handover bag, the model and the taught key positions, with the derived channels."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String
    path = tmp_path_factory.mktemp("viz") / "derived.mcap"
    keys = [m for m in read_raw(TEACHING, ["/kp_recorder/key_positions"])][-1]
    log = Warnings()
    with BagWriter(path) as writer:
        _copy_topics(writer, HANDOVER)
        writer.add_topic("/kp_learner/model", "std_msgs/msg/String")
        writer.add_topic("/kp_recorder/key_positions", keys.type_name)
        derived = viz.DerivedChannels(viz.BagSink(writer), logger=log)
        for k, message in enumerate(read_raw(HANDOVER)):
            if k == 0:  # latched topics: in a bag they come first
                model = serialize_message(String(data=MODEL.read_text()))
                for topic, data in (("/kp_learner/model", model), ("/kp_recorder/key_positions", keys.data)):
                    writer.write(topic, data, message.log_time)
                    derived.on_message(topic, data, message.log_time)
            writer.write(message.topic, message.data, message.log_time, message.publish_time)
            derived.on_message(message.topic, message.data, message.log_time)
    assert not log.lines, log.lines
    return path


def decode_bag(path: Path):
    """topic -> [(log_time, message)] as mcap_ros2 decodes them; and the channels and schemas."""
    messages = defaultdict(list)
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for _, channel, message, ros in reader.iter_decoded_messages():
            messages[channel.topic].append((message.log_time, ros))
    channels = {c.topic: c for c in summary.channels.values()}
    schemas = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    return messages, channels, schemas


@pytest.fixture(scope="module")
def decoded(derived_bag):
    return decode_bag(derived_bag)


def _ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def _matrix(rotation) -> np.ndarray:
    return quat.to_matrix([rotation.x, rotation.y, rotation.z, rotation.w])


def _vector(v) -> np.ndarray:
    return np.array([v.x, v.y, v.z])


def check_tf(messages, tf_divider: int = 10, frames=("drill",)) -> int:
    """``/tf`` holds the forward kinematics of the recorded joint states; returns how many arm transforms it has.

    The messages of the task ``frames`` (from their poses) aside, every message is the arm's.

    Each arm message is stamped and logged at the log time of a joint state; chained down the tree
    (with ``/tf_static``) it gives the hand's pose Pinocchio computes from that state, to 1e-9. One
    per ``tf_divider`` joint states of a new stamp (a lockstep sim republishes a waiting state).
    """
    (_, static), *_ = messages["/tf_static"]
    fixed = {t.child_frame_id: t for t in static.transforms}
    assert {(t.header.frame_id, c) for c, t in fixed.items()} == {
        ("panda_link7", "panda_link8"), ("panda_link8", "panda_hand"), ("panda_hand", "panda_hand_tcp")}
    states, new_stamps, last = defaultdict(list), 0, None  # log time -> the joint states logged then
    for log_time, state in messages["/joint_states"]:
        states[log_time].append(state)
        new_stamps += _ns(state.header.stamp) != last
        last = _ns(state.header.stamp)
    robot = PandaModel()
    arm = [message for message in messages["/tf"] if message[1].transforms[0].child_frame_id not in frames]
    assert len(arm) == math.ceil(new_stamps / tf_divider) > 0
    joints = set(link_kinematics()[0])
    for log_time, message in arm:
        tree = {t.child_frame_id: t for t in message.transforms}
        assert set(tree) == {"panda_link1", "panda_link2", "panda_link3", "panda_link4", "panda_link5",
                             "panda_link6", "panda_link7", "panda_leftfinger", "panda_rightfinger"}
        assert {_ns(t.header.stamp) for t in message.transforms} == {log_time}
        tree.update(fixed)
        position, rotation, link = np.zeros(3), np.eye(3), "panda_hand_tcp"
        while link != "panda_link0":  # the hand's pose chained down the tree
            transform = tree[link]
            position = _matrix(transform.transform.rotation) @ position + _vector(transform.transform.translation)
            rotation = _matrix(transform.transform.rotation) @ rotation
            link = transform.header.frame_id
        errors = []
        for state in states[log_time]:  # the joint state(s) logged at that time
            assert joints == set(state.name)
            q = dict(zip(state.name, state.position))
            expected_position, expected_rotation = robot.forward_kinematics([q[f"panda_joint{i}"] for i in range(1, 8)])
            errors.append(max(np.abs(position - expected_position).max(), np.abs(rotation - expected_rotation).max()))
        assert errors and min(errors) < TCP_CHAIN_TOLERANCE, (log_time, errors)
    return len(arm)


def check_description(messages, channels) -> None:
    """``robot_description`` is a latched URDF whose moving joints are those of ``/joint_states``."""
    import pinocchio as pin
    description = messages["/robot_description"][0][1].data
    root = ElementTree.fromstring(description)
    moving = {j.get("name") for j in root.findall("joint") if j.get("type") != "fixed"}
    assert all(moving == set(state.name) for _, state in messages["/joint_states"])
    assert pin.buildModelFromXML(description).nq == 9
    meshes = [m.get("filename") for m in root.iter("mesh")]
    assert meshes and all(uri.startswith("file://") and Path(urlparse(uri).path).is_file() for uri in meshes)
    assert {link.get("name") for link in root.findall("link")} >= {"panda_link0", "panda_hand_tcp"}
    for topic in ("/robot_description", "/tf_static", "/kp_viz/scene"):
        (offer,) = yaml.safe_load(channels[topic].metadata["offered_qos_profiles"])
        assert (offer["reliability"], offer["durability"], offer["depth"]) == ("reliable", "transient_local", 1)
    (offer,) = yaml.safe_load(channels["/tf"].metadata["offered_qos_profiles"])
    assert (offer["durability"], offer["depth"]) == ("volatile", 100)


def check_scene(messages, scene: str = "drill") -> None:
    """The scene's markers are the parts of ``viz.SCENES[scene]``, one each, those not in panda_link0 frame-locked."""
    (_, markers), *_ = messages["/kp_viz/scene"]
    clear, *markers = markers.markers
    assert clear.action == viz.DELETEALL
    parts = viz.SCENES[scene].parts
    assert len(markers) == len(parts)
    for marker, part in zip(markers, parts):
        assert (marker.ns, marker.type, marker.header.frame_id) == (part.ns, part.kind, part.frame), part.name
        assert marker.frame_locked == (part.frame != "panda_link0"), part.name
        assert np.allclose(_vector(marker.pose.position), part.center, atol=1e-12), part.name
        o = marker.pose.orientation
        assert np.allclose([o.x, o.y, o.z, o.w], part.orientation, atol=1e-12), part.name
        assert np.allclose(_vector(marker.scale), 2 * np.array(part.half_size), atol=1e-12), part.name
        assert np.allclose([marker.color.r, marker.color.g, marker.color.b, marker.color.a], part.color), part.name


def check_bag_draws_in_foxglove(path: Path, scene: str = "drill", tf_divider: int = 10) -> dict:
    """A bag the package recorded with ``scene`` and ``tf_divider`` holds the derived channels (what
    test_integration checks of make demo's bags)."""
    messages, channels, _ = decode_bag(path)
    check_tf(messages, tf_divider, frames=("drill", *viz.SCENES[scene].frames))
    check_description(messages, channels)
    check_scene(messages, scene)
    return messages


def test_tf_holds_the_forward_kinematics_of_the_recorded_joint_states(decoded):
    messages, _, _ = decoded
    check_tf(messages)


def test_each_drill_pose_is_a_transform_of_the_drill_frame(decoded):
    messages, _, _ = decoded
    drill = {log_time: m.transforms[0] for log_time, m in messages["/tf"] if m.transforms[0].child_frame_id == "drill"}
    poses = messages["/drill/pose"]
    assert len(drill) == len(poses) > 100
    for log_time, pose in poses:
        transform = drill[log_time]
        assert _ns(transform.header.stamp) == log_time
        assert transform.header.frame_id == "panda_link0"
        assert np.allclose(_vector(transform.transform.translation), _vector(pose.pose.position), atol=1e-12)
        o = pose.pose.orientation
        r = transform.transform.rotation
        assert np.allclose([r.x, r.y, r.z, r.w], [o.x, o.y, o.z, o.w], atol=1e-12)


def test_robot_description_is_a_latched_urdf_whose_joints_match_the_joint_states(decoded):
    messages, channels, _ = decoded
    check_description(messages, channels)
    for topic in ("/kp_viz/model", "/kp_viz/key_positions"):
        (offer,) = yaml.safe_load(channels[topic].metadata["offered_qos_profiles"])
        assert (offer["reliability"], offer["durability"], offer["depth"]) == ("reliable", "transient_local", 1)


def test_derived_schemas_are_ros2msg_texts_with_their_type_hashes(decoded):
    _, channels, schemas = decoded
    expected = {"/tf": "tf2_msgs/msg/TFMessage", "/tf_static": "tf2_msgs/msg/TFMessage",
                "/robot_description": "std_msgs/msg/String", "/kp_viz/scene": "visualization_msgs/msg/MarkerArray",
                "/kp_viz/model": "visualization_msgs/msg/MarkerArray",
                "/kp_viz/tracking_error": "geometry_msgs/msg/Vector3Stamped"}
    for topic, type_name in expected.items():
        assert (schemas[topic].name, schemas[topic].encoding) == (type_name, "ros2msg")
        assert schemas[topic].data.decode() == msg_schemas.ros2msg_schema(type_name)
        # the installed type descriptions' hashes; TFMessage's computed (not installed)
        expected_hash = TF_MESSAGE_HASH if type_name == "tf2_msgs/msg/TFMessage" else type_hash(type_name)
        assert channels[topic].metadata["topic_type_hash"] == expected_hash and expected_hash.startswith("RIHS01_")


#: tf2_msgs/msg/TFMessage's REP-2011 hash on Jazzy, as robot_state_publisher offers /tf (``ros2 topic info -v``)
TF_MESSAGE_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"


@pytest.mark.parametrize("type_name", ["geometry_msgs/msg/TransformStamped", "nav_msgs/msg/Path",
                                       "sensor_msgs/msg/JointState", "visualization_msgs/msg/MarkerArray"])
def test_rihs01_is_the_hash_rosidl_writes(type_name):
    import json
    import sys
    package, _, name = type_name.split("/")
    document = json.loads((Path(sys.prefix) / "share" / package / "msg" / f"{name}.json").read_text())
    assert viz.rihs01(document["type_description_msg"]) == type_hash(type_name)


def test_tf_message_hash_is_jazzys():
    assert viz.tf_message_type_hash() == TF_MESSAGE_HASH


@pytest.mark.parametrize("type_name", ["visualization_msgs/msg/MarkerArray", "std_msgs/msg/String",
                                       "geometry_msgs/msg/Vector3Stamped"])
def test_encoder_writes_what_rclpy_reads(type_name):
    """mcap_ros2's encoder from the ros2msg text writes what rclpy's type support writes: rclpy reads it back
    field for field, and its own serialization of that message has the same length (only the alignment
    padding, which Fast CDR leaves uninitialised, may differ)."""
    from rclpy.serialization import deserialize_message, serialize_message

    from kp_promp.ros.bag import message_class
    examples = {
        "visualization_msgs/msg/MarkerArray": {"markers": [
            viz._marker("a", 1, viz.TRIANGLE_LIST, "panda_link0", 1_500_000_001, position=(0.1, -0.2, 0.3),
                        orientation=(0.0, 0.6, 0.0, 0.8), scale=(1, 2, 3), color=(0.1, 0.2, 0.3, 0.4),
                        points=np.arange(9.0).reshape(3, 3) / 7, text="x", frame_locked=True),
            viz._marker("", 0, viz.CUBE, "drill", 0, action=viz.DELETEALL)]},
        "std_msgs/msg/String": {"data": "<robot name='ä'/>"},
        "geometry_msgs/msg/Vector3Stamped": {"header": viz._header(2_000_000_003, "panda_link0"),
                                             "vector": viz._xyz([1e-3, -2.5, np.pi])}}
    data = viz.encode(examples[type_name], type_name)
    message = deserialize_message(data, message_class(type_name))
    again = serialize_message(message)
    assert len(again) == len(data) and deserialize_message(again, message_class(type_name)) == message
    if type_name == "visualization_msgs/msg/MarkerArray":
        first, clear = message.markers
        assert (first.ns, first.id, first.type, first.text, first.frame_locked, clear.action) == (
            "a", 1, viz.TRIANGLE_LIST, "x", True, viz.DELETEALL)
        assert (first.header.stamp.sec, first.header.stamp.nanosec, first.pose.orientation.y) == (1, 500_000_001, 0.6)
        assert [[q.x, q.y, q.z] for q in first.points] == (np.arange(9.0).reshape(3, 3) / 7).tolist()
    elif type_name == "std_msgs/msg/String":
        assert message.data == "<robot name='ä'/>"
    else:
        assert [message.vector.x, message.vector.y, message.vector.z] == [1e-3, -2.5, np.pi]


def test_tf_message_schema_is_the_vendored_upstream_text_with_installed_dependencies():
    import importlib.util
    spec = importlib.util.spec_from_file_location("gen_msg_schemas", REPO / "tools" / "gen_msg_schemas.py")
    generator = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(generator)
    text = msg_schemas.ros2msg_schema("tf2_msgs/msg/TFMessage")
    root, *dependencies = text.split("\n" + "=" * 80 + "\n")
    assert root + "\n" == generator.VENDORED["tf2_msgs/msg/TFMessage"] + "\n"
    assert dependencies[0] == "MSG: geometry_msgs/TransformStamped\n" + msg_schemas.ros2msg_schema(
        "geometry_msgs/msg/TransformStamped").split("\n" + "=" * 80 + "\n")[0]
    for type_name in (*generator.VENDORED, "std_srvs/srv/Trigger_Request", "std_srvs/srv/Trigger_Response"):
        assert type_name in generate_dynamic(type_name, msg_schemas.ros2msg_schema(type_name))


def test_scene_markers_are_the_sims_objects_in_their_frames(decoded):
    check_scene(decoded[0])


def _sim_model(scene: str):
    """The sim's MuJoCo model of the task ``scene`` (sim_bridge/tasks.py), at its default configuration."""
    import mujoco

    from sim_bridge.model import build_model
    from sim_bridge.peg_in_hole import add_peg_in_hole
    from sim_bridge.plate_pushing import add_plate
    from sim_bridge.tasks import TASKS
    adders = {"drill": None, "peg_in_hole": add_peg_in_hole, "plate_pushing": add_plate}
    assert set(adders) == set(TASKS) == set(viz.SCENES)  # a scene per task of the sim
    model = build_model(task=adders[scene])
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


def _in_frame(data, frame_body: int, position, rotation) -> tuple[np.ndarray, np.ndarray]:
    """A world pose (position (3,), rotation (3, 3)) in the frame of the body ``frame_body``."""
    frame_rotation = data.xmat[frame_body].reshape(3, 3)
    return frame_rotation.T @ (position - data.xpos[frame_body]), frame_rotation.T @ rotation


#: Geoms the scenes do not draw: the floor, the pusher (it publishes no pose) and the drill the peg and
#: plate scenes park out of reach (unnamed geoms: the table's legs and the robot's meshes).
UNDRAWN = {"floor", "pusher_paddle", "pusher_arm"}


@pytest.mark.parametrize("scene", list(viz.SCENES))
def test_scene_parts_are_the_sims_geometry(scene):
    """Every part that draws a geom of the sim's model has that geom's shape, size, colour and pose in
    the part's frame; every world geom of the task is drawn; the drawings that are no geom (the peg's
    round ends, the plate's target) have the sim's numbers."""
    import mujoco

    from sim_bridge.peg_in_hole import PEG_LENGTH, PEG_RADIUS
    from sim_bridge.plate_pushing import CENTRE, PLATE_HEIGHT
    from sim_bridge.plate_trials import SUCCESS_RADIUS
    from sim_bridge.scenarios import TABLE_TOP
    model, data = _sim_model(scene)
    kinds = {mujoco.mjtGeom.mjGEOM_BOX: viz.CUBE, mujoco.mjtGeom.mjGEOM_CYLINDER: viz.CYLINDER,
             mujoco.mjtGeom.mjGEOM_CAPSULE: viz.CYLINDER}  # a capsule: a cylinder and two spheres
    parts = {part.name: part for part in viz.SCENES[scene].parts}
    assert len(parts) == len(viz.SCENES[scene].parts)
    drawn = set()
    for part in parts.values():
        frame = model.body(part.frame).id
        try:
            geom = model.geom(part.name)
        except KeyError:
            continue  # no geom: checked below
        drawn.add(part.name)
        center, rotation = _in_frame(data, frame, data.geom_xpos[geom.id], data.geom_xmat[geom.id].reshape(3, 3))
        assert kinds[int(geom.type[0])] == part.kind, part.name
        size = geom.size if part.kind == viz.CUBE else geom.size[[0, 0, 1]]  # cylinder: radius, half length
        assert np.allclose(size, part.half_size, atol=1e-12), part.name
        assert np.allclose(center, part.center, atol=1e-12), part.name
        assert np.allclose(rotation, quat.to_matrix(part.orientation), atol=1e-12), part.name
        assert np.allclose(geom.rgba[:3], part.color[:3]), part.name  # the plate's alpha is its own
    names = {model.geom(g).name for g in range(model.ngeom)}
    task = {name for name in names - UNDRAWN - {""} if not name.startswith("panda_")
            and (scene == "drill" or not name.startswith("drill_"))}
    assert drawn == task
    if scene == "peg_in_hole":  # the peg's ends; its frame is the TCP, which /tf has from the joint states
        peg = model.geom("peg")
        half = float(peg.size[1])
        assert np.isclose(2 * (half + peg.size[0]), PEG_LENGTH) and np.isclose(peg.size[0], PEG_RADIUS)
        for end, sign in (("peg_tip", 1), ("peg_end", -1)):
            assert parts[end].kind == viz.SPHERE and np.allclose(parts[end].half_size, PEG_RADIUS, atol=1e-12)
            assert np.allclose(parts[end].center, np.add(parts["peg"].center, [0, 0, sign * half]), atol=1e-12)
        assert "panda_hand_tcp" in {child for _, child, _, _ in link_kinematics()[1]}
        tcp, _ = PandaModel().forward_kinematics(data.qpos[:7])
        assert np.allclose(data.xpos[model.body("panda_hand_tcp").id], tcp, atol=1e-9)  # the sim's TCP is tf's
    if scene == "plate_pushing":  # the target, flat on the table; the centre marks on the table and the plate
        target, mark, plate_mark = parts["success_radius"], parts["target_centre"], parts["plate_centre"]
        assert np.allclose(target.half_size[:2], SUCCESS_RADIUS, atol=1e-12)
        for part in (target, mark):
            assert part.kind == viz.CYLINDER and part.frame == "panda_link0"
            assert np.allclose(part.center[:2], CENTRE, atol=1e-12)
            assert np.isclose(part.center[2] - part.half_size[2], TABLE_TOP, atol=1e-12)
        assert np.isclose(plate_mark.center[2] - plate_mark.half_size[2], PLATE_HEIGHT / 2, atol=1e-12)
        assert plate_mark.frame == "plate" and np.allclose(plate_mark.center[:2], 0.0, atol=1e-12)


@pytest.mark.parametrize("scene", list(viz.SCENES))
def test_each_scene_decodes_with_its_frames(scene, tmp_path):
    """DerivedChannels(scene=...) writes that scene's markers (mcap_ros2's decoder reads them back), and a
    pose of each of the scene's frames becomes that frame's transform, besides the frames asked for."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    path = tmp_path / f"{scene}.mcap"
    log = Warnings()
    pose = PoseStamped()
    pose.header.frame_id, pose.pose.position.x, pose.pose.orientation.w = "panda_link0", 0.5, 1.0
    with BagWriter(path) as writer:
        derived = viz.DerivedChannels(viz.BagSink(writer), logger=log, scene=scene)
        assert derived.frames == tuple(dict.fromkeys(["drill", *viz.SCENES[scene].frames]))
        for k, frame in enumerate(derived.frames):
            writer.add_topic(f"/{frame}/pose", "geometry_msgs/msg/PoseStamped")
            data = serialize_message(pose)
            writer.write(f"/{frame}/pose", data, 1000 + k)
            derived.on_message(f"/{frame}/pose", data, 1000 + k)
    assert not log.lines, log.lines
    messages, _, _ = decode_bag(path)
    check_scene(messages, scene)
    assert [m.transforms[0].child_frame_id for _, m in messages["/tf"]] == list(derived.frames)


def test_an_unknown_scene_is_refused_with_the_known_ones():
    with pytest.raises(ValueError, match="scene must be one of drill, peg_in_hole, plate_pushing, not 'kitchen'"):
        viz.DerivedChannels(MemorySink(), scene="kitchen")


def test_model_markers_show_the_prediction_for_the_drill_pose(decoded):
    messages, _, _ = decoded
    model = KPModel.from_json(MODEL.read_text())
    (_, first), *later = messages["/kp_viz/model"]
    poses = messages["/drill/pose"]
    # computed once the first drill pose arrived, for that pose
    p = poses[0][1].pose
    drill = Pose.create([p.position.x, p.position.y, p.position.z],
                        [p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w])
    prediction = model.predict({"drill": drill})
    by_ns = defaultdict(list)
    for marker in first.markers[1:]:
        by_ns[marker.ns].append(marker)
    assert first.markers[0].action == viz.DELETEALL
    keys = sorted(by_ns["key_positions"], key=lambda m: m.id)
    assert len(keys) == model.n_key_positions == len(by_ns["key_ellipsoids_2sigma"]) == len(by_ns["key_labels"])
    for marker, key in zip(keys, prediction["key_positions"]):
        assert np.allclose(_vector(marker.pose.position), key["position"], atol=1e-12)
        assert (marker.color.r > marker.color.g) == (key["gripper"] == "closed")
    for marker, key in zip(sorted(by_ns["key_ellipsoids_2sigma"], key=lambda m: m.id), prediction["key_positions"]):
        # the ellipsoid's axes are the covariance's eigenvectors, its diameters 4 sigma
        rotation = _matrix(marker.pose.orientation)
        covariance = rotation @ np.diag((_vector(marker.scale) / 4.0) ** 2) @ rotation.T
        assert np.allclose(covariance, key["position_covariance"], atol=1e-10)
    (path,), (tube,) = by_ns["mean_path"], by_ns["tube_2sigma"]
    mean, _ = model.trajectory_distribution(np.linspace(0, model.timing.total, 60), {"drill": drill})
    assert np.allclose([_vector(p) for p in path.points], mean, atol=1e-12)
    assert len(tube.points) == 6 * 12 * 59 and 0 < tube.color.a < 1
    # the handover pushes the drill: the markers follow it, at most twice a second of log time
    assert later and all(b[0] - a[0] >= 0.5e9 for a, b in zip(messages["/kp_viz/model"], later))


def test_taught_key_positions_and_tracking_error(decoded):
    messages, _, _ = decoded
    (_, keys), = messages["/kp_recorder/key_positions"]
    (_, markers), = messages["/kp_viz/key_positions"]
    spheres = [m for m in markers.markers if m.ns == "taught_keys"]
    assert [_vector(m.pose.position).tolist() for m in spheres] == [_vector(p.position).tolist() for p in keys.poses]
    robot = PandaModel()
    states = {_ns(s.header.stamp): s for _, s in messages["/joint_states"]}
    references = {_ns(r.header.stamp): r for _, r in messages["/kp_controller/reference"]}
    errors = messages["/kp_viz/tracking_error"]
    assert len(errors) > 0.9 * len(references)
    reference_at = {log_time: r for log_time, r in messages["/kp_controller/reference"]}
    for log_time, error in errors:  # stamped and logged at its reference's log time
        assert _ns(error.header.stamp) == log_time
        reference = reference_at[log_time]
        state = states[_ns(reference.header.stamp)]  # the joint state of the reference's stamp
        q = dict(zip(state.name, state.position))
        tcp, _ = robot.forward_kinematics([q[f"panda_joint{i}"] for i in range(1, 8)])
        assert np.allclose(_vector(error.vector), tcp - _vector(reference.pose.position), atol=1e-12)
    assert max(np.linalg.norm(_vector(e.vector)) for _, e in errors) < 0.05


def test_sigma_tube_is_the_marginal_ellipse_across_the_path():
    x = np.linspace(0.0, 1.0, 11)
    mean = np.stack([x, np.zeros_like(x), np.full_like(x, 0.3)], axis=1)
    mean = np.insert(mean, 5, mean[5], axis=0)  # a rest: the path stands still for a sample
    sigma_y, sigma_z = 0.01, 0.03
    covariance = np.tile(np.diag([0.05**2, sigma_y**2, sigma_z**2]), (len(mean), 1, 1))
    vertices = viz.sigma_tube(mean, covariance, sigmas=2.0, sides=16)
    assert vertices.shape == (6 * 16 * (len(mean) - 1), 3) and np.all(np.isfinite(vertices))
    assert np.allclose(((vertices[:, 1] / (2 * sigma_y)) ** 2 + ((vertices[:, 2] - 0.3) / (2 * sigma_z)) ** 2), 1.0)
    assert np.all(np.isin(np.round(vertices[:, 0], 12), np.round(x, 12)))


def test_robot_description_modes():
    import pinocchio as pin
    boxes = viz.robot_description("box")
    root = ElementTree.fromstring(boxes)
    assert not list(root.iter("mesh")) and len(list(root.iter("box"))) >= 20
    assert all(min(float(v) for v in b.get("size").split()) > 0 for b in root.iter("box"))
    assert pin.buildModelFromXML(boxes).nq == 9
    hand = next(link for link in root.findall("link") if link.get("name") == "panda_hand")
    assert 0.15 < max(float(v) for v in hand.find("visual/geometry/box").get("size").split()) < 0.25
    assert "package://example-robot-data/" in viz.robot_description("package")
    assert viz.mesh_file(next(ElementTree.fromstring(viz.robot_description("file")).iter("mesh")).get("filename"))
    assert viz.mesh_file("file:///etc/passwd") is None and viz.mesh_file("http://x/y.dae") is None
    with pytest.raises(ValueError):
        viz.robot_description("obj")


def _decode_marker_array(data: bytes) -> list:
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import MarkerArray
    return list(deserialize_message(data, MarkerArray).markers)


def test_model_markers_of_a_context_model_follow_the_plate():
    """A plate-pushing model (context plate.x, plate.y): its key positions and mean path are eq. 5 at the
    context the plate's pose gives, and move with the plate."""
    from geometry_msgs.msg import PoseStamped
    from std_msgs.msg import String
    from sim_bridge.plate_trials import learn_plate_model
    model = learn_plate_model()
    log = Warnings()
    sink = MemorySink()
    derived = viz.DerivedChannels(sink, logger=log, frames=(), scene="plate_pushing", model_period=0.0)
    derived.on_message("/kp_learner/model", String(data=model.to_json()), 1)
    assert "/kp_viz/model" not in sink.messages  # no plate pose yet: waits
    for k, (x, y) in enumerate(((0.52, -0.13), (0.58, -0.20))):
        plate = PoseStamped()
        plate.header.frame_id = "panda_link0"
        plate.pose.position.x, plate.pose.position.y, plate.pose.orientation.w = x, y, 1.0
        derived.on_message("/plate/pose", plate, 10 + k)
        (_, data), = sink.messages["/kp_viz/model"][k:k + 1]
        markers = _decode_marker_array(data)
        keys = sorted((m for m in markers if m.ns == "key_positions"), key=lambda m: m.id)
        expected = model.predict({}, np.array([x, y]))["key_positions"]
        assert len(keys) == len(expected) == model.n_key_positions
        for marker, key in zip(keys, expected):
            assert np.allclose(_vector(marker.pose.position), key["position"], atol=1e-12)
    assert not log.lines, log.lines
    first, second = (_decode_marker_array(d) for _, d in sink.messages["/kp_viz/model"][:2])
    begin = [next(m for m in markers if m.ns == "key_positions" and m.id == 1) for markers in (first, second)]
    assert np.linalg.norm(_vector(begin[1].pose.position) - _vector(begin[0].pose.position)) > 0.05


class MemorySink:
    def __init__(self, recorded=()):
        self.topics, self.messages = set(recorded), defaultdict(list)

    def has(self, topic):
        return topic in self.topics

    def add(self, topic, type_name, qos):
        self.topics.add(topic)

    def write(self, topic, data, log_time):
        self.messages[topic].append((log_time, data))


def test_bad_input_is_warned_about_and_never_raises():
    log = Warnings()
    sink = MemorySink()
    derived = viz.DerivedChannels(sink, logger=log)
    derived.on_message("/joint_states", b"\x00\x01\x00\x00garbage", 1)
    derived.on_message("/kp_learner/model", b"\x00\x01\x00\x00\x05\x00\x00\x00{no}\x00", 2)
    from geometry_msgs.msg import PoseStamped
    bad = PoseStamped()
    bad.pose.orientation.w = 0.0  # not a unit quaternion
    derived.on_message("/drill/pose", bad, 3)
    derived.on_message("/kp_controller/events", b"\x00\x01\x00\x00\x02\x00\x00\x00[\x00", 4)
    assert len(log.lines) == 4 and all("ignored a message" in line for line in log.lines)
    assert set(sink.messages) == {"/robot_description", "/tf_static", "/kp_viz/scene"}


def test_a_topic_recorded_from_the_graph_is_not_derived():
    from sensor_msgs.msg import JointState
    from rclpy.serialization import serialize_message
    log = Warnings()
    sink = MemorySink(recorded={"/tf"})
    derived = viz.DerivedChannels(sink, logger=log, tf_divider=1)
    state = JointState(name=list(link_kinematics()[0]), position=[0.0] * 9)
    derived.on_message("/joint_states", serialize_message(state), 10)
    assert "/tf" not in sink.messages and "/tf_static" in sink.messages
    assert log.lines == ["/tf is recorded from the graph: not deriving it"]


def test_recorder_writes_the_derived_channels(ros, launch, tmp_path):
    """The real mcap_recorder writes the derived channels by default, and not with derived_channels:=false."""
    from sensor_msgs.msg import JointState

    from kp_promp.ros.common import RELIABLE
    paths = tmp_path / "derived.mcap", tmp_path / "plain.mcap"
    recorders = [launch("mcap_recorder", "-o", str(paths[0]), "/joint_states"),
                 launch("mcap_recorder", "-o", str(paths[1]), "/joint_states", "/tf", "--ros-args",
                        "-p", "derived_channels:=false")]
    publisher = ros.node.create_publisher(JointState, "/joint_states", RELIABLE)
    names = list(link_kinematics()[0])
    sent = []  # joint states published once both recorders subscribed

    def publish():
        state = JointState(name=names, position=[0.01 * len(sent)] * 7 + [0.02, 0.02])
        state.header.stamp.sec = len(sent) + 1
        publisher.publish(state)
        if publisher.get_subscription_count() > 1:
            sent.append(state)
        return len(sent) > 100

    assert ros.spin_until(publish, 30.0)
    for recorder in recorders:
        assert recorder.stop() == 0, recorder.output()
    counts = bag_summary(paths[0]).counts()
    assert counts["/joint_states"] >= 100 and check_tf(check_bag_draws_in_foxglove(paths[0])) >= 10
    assert counts["/tf_static"] == counts["/robot_description"] == counts["/kp_viz/scene"] == 1  # a short bag
    assert set(bag_summary(paths[1]).counts()) == {"/joint_states"}


def test_a_recorder_of_the_plate_scene_draws_the_plate_where_its_poses_put_it(ros, launch, tmp_path):
    """mcap_recorder with scene:=plate_pushing: the plate scene's markers, each plate pose a transform of the
    frame the plate is drawn in (the recorder's frames take the scene's), the arm as ever."""
    from geometry_msgs.msg import PoseStamped
    from sensor_msgs.msg import JointState

    from kp_promp.ros.common import RELIABLE
    path = tmp_path / "plate.mcap"
    recorder = launch("mcap_recorder", "-o", str(path), "/joint_states", "/plate/pose", "--ros-args",
                      "-p", "scene:=plate_pushing", "-p", "tf_divider:=1")
    states = ros.node.create_publisher(JointState, "/joint_states", RELIABLE)
    plates = ros.node.create_publisher(PoseStamped, "/plate/pose", RELIABLE)
    names, sent = list(link_kinematics()[0]), []

    def publish():
        state, pose = JointState(name=names, position=[0.0] * 9), PoseStamped()
        state.header.stamp.sec = pose.header.stamp.sec = len(sent) + 1
        pose.header.frame_id, pose.pose.orientation.w = "panda_link0", 1.0
        pose.pose.position.x, pose.pose.position.y = 0.55, -0.2 + 0.001 * len(sent)
        states.publish(state)
        plates.publish(pose)
        if states.get_subscription_count() and plates.get_subscription_count():
            sent.append(pose)
        return len(sent) >= 20

    assert ros.spin_until(publish, 30.0)
    assert recorder.stop() == 0, recorder.output()
    messages = check_bag_draws_in_foxglove(path, "plate_pushing", tf_divider=1)
    plate = [t for _, m in messages["/tf"] for t in m.transforms if t.child_frame_id == "plate"]
    recorded = messages["/plate/pose"]
    assert len(plate) == len(recorded) >= 20
    for transform, (_, pose) in zip(plate, recorded):
        assert transform.header.frame_id == "panda_link0"
        assert np.allclose(_vector(transform.transform.translation), _vector(pose.pose.position), atol=1e-12)


def test_bringup_derives_the_scene_of_each_sim_scenario_as_the_sim_does():
    from kp_promp.ros.bringup import SCENE_NAMES, scene_of
    from sim_bridge.tasks import ALL_SCENARIO_NAMES, task_of
    assert SCENE_NAMES == tuple(viz.SCENES)
    assert {name: scene_of(name) for name in ALL_SCENARIO_NAMES} == {name: task_of(name) for name in ALL_SCENARIO_NAMES}


def test_a_reference_before_its_joint_state_gets_its_tracking_error_when_the_state_comes():
    """A recorder that falls behind takes the 100 Hz references ahead of the 1 kHz joint states they belong to."""
    from geometry_msgs.msg import PoseStamped
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    from kp_promp.robot import JOINT_NAMES, READY_CONFIGURATION
    sink = MemorySink()
    derived = viz.DerivedChannels(sink, logger=Warnings())
    state = JointState(name=list(JOINT_NAMES), position=[*READY_CONFIGURATION, 0.03, 0.03])
    state.header.stamp.sec = 7
    reference = PoseStamped()
    reference.header.stamp.sec, reference.header.frame_id = 7, "panda_link0"
    reference.pose.position.x, reference.pose.orientation.w = 0.3, 1.0
    derived.on_message("/kp_controller/reference", serialize_message(reference), 100)
    assert "/kp_viz/tracking_error" not in sink.messages
    derived.on_message("/joint_states", serialize_message(state), 200)
    ((log_time, data),) = sink.messages["/kp_viz/tracking_error"]
    from kp_promp.ros.bag import message_class
    from rclpy.serialization import deserialize_message
    error = deserialize_message(data, message_class("geometry_msgs/msg/Vector3Stamped"))
    tcp, _ = PandaModel().forward_kinematics(READY_CONFIGURATION)
    assert log_time == _ns(error.header.stamp) == 100  # at the reference's log time
    assert np.allclose(_vector(error.vector), tcp - [0.3, 0.0, 0.0], atol=1e-12)
