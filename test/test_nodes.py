"""The kp_promp nodes as processes over real DDS: recorder and learner (kp_controller: test_controller_node).

These tests publish joint states and poses from the test process (no simulator); the
end-to-end runs with the MuJoCo bridge are in test_integration.py.
"""

import json
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from rclpy.duration import Duration
from geometry_msgs.msg import PoseArray, PoseStamped
from nav_msgs.msg import Path as NavPath
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from synthetic import demo_set, drill_pose, pick_and_place

from kp_promp.demonstration import Demonstration
from kp_promp.model import KPModel
from kp_promp.robot import JOINT_NAMES, READY_CONFIGURATION, PandaModel
from kp_promp.ros import controller as controller_node
from kp_promp.ros import learner as learner_node
from kp_promp.ros import recorder as recorder_node
from kp_promp.ros.common import LATCHED, RELIABLE

PARAMETERS_LEARNER = learner_node.PARAMETERS

DRILL = ([0.5, -0.3, 0.0], [0.0, 0.0, 0.19866933, 0.98006658])
CONFIGURATIONS = [READY_CONFIGURATION + offset for offset in
                  ([0, 0, 0, 0, 0, 0, 0], [-0.4, 0.3, 0, 0.2, 0, -0.1, 0], [-0.4, 0.45, 0, 0.3, 0, -0.2, 0],
                   [0.6, 0.1, 0, 0.1, 0, 0, 0], [0.6, 0.25, 0, 0.15, 0, 0, 0])]
FINGERS = [0.04, 0.04, 0.025, 0.025, 0.04]  # per finger: open, open, closed on the drill, ..., open


class Publisher:
    """Joint states and a drill pose from the test node, as a robot and a camera would."""

    def __init__(self, ros):
        self.ros = ros
        self.q, self.finger = READY_CONFIGURATION.copy(), 0.04
        self.joint_pub = ros.node.create_publisher(JointState, "/joint_states", RELIABLE)
        self.pose_pub = ros.node.create_publisher(PoseStamped, "/drill/pose", RELIABLE)
        self.nan, self.camera_on, self.stamp_offset, self.velocity = False, True, 0.0, 0.0
        self.timer = ros.node.create_timer(0.005, self.publish)

    def publish(self):
        message = JointState(name=list(JOINT_NAMES))
        message.header.stamp = (self.ros.node.get_clock().now() + Duration(seconds=self.stamp_offset)).to_msg()
        q = np.full(7, np.nan) if self.nan else self.q
        message.position = [*map(float, q), self.finger, self.finger]
        message.velocity = [self.velocity] * 7 + [0.0, 0.0]
        self.joint_pub.publish(message)
        if not self.camera_on:
            return
        pose = PoseStamped()
        pose.header.frame_id, pose.header.stamp = "panda_link0", message.header.stamp
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = DRILL[0]
        o = pose.pose.orientation
        o.x, o.y, o.z, o.w = DRILL[1]
        self.pose_pub.publish(pose)

    def wait_for_subscriber(self):
        assert self.ros.spin_until(lambda: self.joint_pub.get_subscription_count() > 0
                                   and self.pose_pub.get_subscription_count() > 0, 20.0)


def call(ros, name):
    return ros.call(Trigger, f"/kp_recorder/{name}")


def wait_for_recorder(ros):
    """Until a newly started recorder's latched key positions arrive: its services are matched.

    The endpoints of a recorder of an earlier test can linger in discovery; a call that only
    waits for the service to be ready may go to that one and never be answered.
    """
    keys = []
    subscription = ros.node.create_subscription(PoseArray, "/kp_recorder/key_positions", keys.append, LATCHED)
    assert ros.spin_until(lambda: keys, 20)
    ros.node.destroy_subscription(subscription)


def teach(ros, publisher, configurations=CONFIGURATIONS, fingers=FINGERS):
    assert ros.spin_until(lambda: call(ros, "start_demo").success, 20)  # once it sees the robot
    for q, finger in zip(configurations, fingers):
        publisher.q, publisher.finger = q, finger
        ros.spin_for(0.1)  # a few joint states at the new configuration
        response = call(ros, "insert_here")
        assert response.success, response.message
    return call(ros, "finish_demo")


def test_recorder_session_writes_the_demonstration(ros, launch, tmp_path):
    recorder = launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={tmp_path}")
    events, keys = [], []
    ros.node.create_subscription(String, "/kp_recorder/events", lambda m: events.append(json.loads(m.data)), RELIABLE)
    ros.node.create_subscription(PoseArray, "/kp_recorder/key_positions", keys.append, LATCHED)
    publisher = Publisher(ros)
    publisher.wait_for_subscriber()
    # wrong order: nothing to insert into or finish
    assert "call start_demo first" in call(ros, "insert_here").message
    assert not call(ros, "finish_demo").success
    finished = teach(ros, publisher)
    assert finished.success and "demo_001.json" in finished.message
    demo = Demonstration.load(tmp_path / "demo_001.json")
    robot = PandaModel()
    for k, (q, key) in enumerate(zip(CONFIGURATIONS, demo.key_poses)):
        position, rotation = robot.forward_kinematics(q)
        np.testing.assert_allclose(key.pose.position, position, atol=1e-9, err_msg=f"key {k}")
        np.testing.assert_allclose(key.pose.rotation, rotation, atol=1e-9)
    assert demo.gripper == ("open", "open", "closed", "closed", "open")
    np.testing.assert_allclose(demo.frames["drill"].position, DRILL[0])
    np.testing.assert_allclose(demo.start_joint_positions, CONFIGURATIONS[0])
    assert ros.spin_until(lambda: len(events) >= 9 and keys and len(keys[-1].poses) == 5)
    assert [e["event"] for e in events[:3]] == ["insert_here", "finish_demo", "start_demo"]
    assert events[0]["ok"] is False and events[-1] == {**events[-1], "event": "finish_demo", "ok": True, "demo": 1}
    # start twice is refused with a message, a second demonstration gets the next number
    assert call(ros, "start_demo").success
    assert "in progress" in call(ros, "start_demo").message
    assert call(ros, "discard_demo").success
    assert recorder.alive()


def test_recorder_makes_a_stop_of_an_insert_here_without_moving(ros, launch, tmp_path):
    """Within stop_distance (2 mm) and stop_angle (0.02 rad) of the previous key the recorder stores its pose again."""
    launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={tmp_path}")
    events = []
    ros.node.create_subscription(String, "/kp_recorder/events", lambda m: events.append(json.loads(m.data)), RELIABLE)
    publisher = Publisher(ros)
    publisher.wait_for_subscriber()
    wait_for_recorder(ros)
    nudge = np.array([1.0, 0, 0, 0, 0, 0, 0])  # joint 1: the TCP, 0.3 m from its axis, turns about it
    # the held hand (1e-3 rad: 0.3 mm, 1e-3 rad; the fingers close meanwhile), then a move (0.05 rad: 15 mm)
    teach(ros, publisher, [CONFIGURATIONS[0], CONFIGURATIONS[0] + 1e-3 * nudge, CONFIGURATIONS[0] + 0.05 * nudge],
          [0.04, 0.025, 0.025])
    demo = Demonstration.load(tmp_path / "demo_001.json")
    poses = [k.pose.as_list() for k in demo.key_poses]
    assert poses[1] == poses[0] and poses[2] != poses[1]
    assert demo.gripper == ("open", "closed", "closed"), "a stop keeps its own gripper state"
    moved = PandaModel().forward_kinematics(CONFIGURATIONS[0] + 0.05 * nudge)[0]
    np.testing.assert_allclose(demo.key_positions[2], moved, atol=1e-9)
    inserts = [e["message"] for e in events if e["event"] == "insert_here"]
    assert "a stop (the pose of key position 1 again)" in inserts[1] and "stop" not in inserts[2]


def test_recorder_refuses_without_fresh_joint_states_and_survives_garbage(ros, launch, tmp_path):
    recorder = launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={tmp_path}", "-p", "joint_state_timeout:=0.2")
    publisher = Publisher(ros)
    publisher.wait_for_subscriber()
    assert ros.spin_until(lambda: call(ros, "start_demo").success, 20)  # once it sees the robot
    publisher.nan = True
    ros.spin_for(0.5)  # only NaN joint states: ignored, the last good one gets old
    response = call(ros, "insert_here")
    assert not response.success and "old" in response.message
    broken = JointState(name=["panda_joint1"], position=[0.0, 1.0])
    ros.node.create_publisher(JointState, "/joint_states", RELIABLE).publish(broken)
    publisher.nan = False
    ros.spin_for(0.2)
    assert call(ros, "insert_here").success
    assert "ignored a joint state" in recorder.output()
    assert recorder.alive()


def test_killed_recorder_loses_no_finished_demonstration(ros, launch, tmp_path):
    tmp_path = tmp_path / "demos"  # (the launch fixture's logs stay outside)
    recorder = launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={tmp_path}")
    publisher = Publisher(ros)
    publisher.wait_for_subscriber()
    assert teach(ros, publisher).success
    assert ros.spin_until(lambda: call(ros, "start_demo").success, 20)  # once it sees the robot
    for q in CONFIGURATIONS[:2]:
        publisher.q = q
        ros.spin_for(0.1)
        assert call(ros, "insert_here").success
    recorder.stop(signal.SIGKILL)
    first = (tmp_path / "demo_001.json").read_bytes()
    keys = []
    ros.node.create_subscription(PoseArray, "/kp_recorder/key_positions", keys.append, LATCHED)
    restarted = launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={tmp_path}")
    assert ros.spin_until(lambda: "restored an unfinished demonstration (2 key positions)" in restarted.output(), 20)
    # the killed process's endpoints linger in discovery: wait until the new one is matched
    # (its latched key positions arrive) before calling its services
    assert ros.spin_until(lambda: any(len(k.poses) == 2 for k in keys), 20)
    for q, finger in zip(CONFIGURATIONS[2:], FINGERS[2:]):
        publisher.q, publisher.finger = q, finger
        ros.spin_for(0.1)
        assert call(ros, "insert_here").success
    finished = call(ros, "finish_demo")
    assert finished.success and "demo_002.json" in finished.message
    assert (tmp_path / "demo_001.json").read_bytes() == first
    assert len(Demonstration.load(tmp_path / "demo_002.json").key_poses) == 5
    assert sorted(p.name for p in tmp_path.iterdir()) == [".lock", "demo_001.json", "demo_002.json"]
    # one recorder per folder: a second one refuses to start and touches nothing
    second = launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={tmp_path}")
    assert ros.spin_until(lambda: not second.alive(), 20)
    assert second.stop() == 2 and "in use by another kp_recorder" in second.output()
    assert restarted.alive()


@pytest.mark.parametrize("damage", ["a directory", "frames as a list", "a 400-digit number", "deep nesting",
                                    "a bad start configuration"])
def test_recorder_sets_a_damaged_journal_aside(ros, launch, tmp_path, damage):
    folder = tmp_path / "demos"
    folder.mkdir()
    journal = folder / ".in_progress.json"
    keys = pick_and_place(drill_pose(0.5, -0.3, 0.1)).to_document()["key_positions"][:2]
    document = {"number": 1, "start": 0.0, "key_positions": keys, "frames": {}, "start_joint_positions": None}
    if damage == "a directory":
        journal.mkdir()
    elif damage == "frames as a list":
        journal.write_text(json.dumps({**document, "frames": ["drill"]}))
    elif damage == "a 400-digit number":
        journal.write_text(json.dumps(document).replace('"start": 0.0', '"start": ' + "9" * 400))
    elif damage == "deep nesting":
        journal.write_text("[" * 100_000 + "]" * 100_000)
    else:
        journal.write_text(json.dumps({**document, "start_joint_positions": [0.0, 1.0, 2.0]}))
    recorder = launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={folder}")
    assert ros.spin_until(lambda: "could not restore" in recorder.output() or not recorder.alive(), 20)
    assert recorder.alive(), recorder.output()
    assert not journal.exists() and len(list(folder.glob(".in_progress.json.*.broken"))) == 1
    wait_for_recorder(ros)
    assert "no demonstration in progress" in call(ros, "finish_demo").message


def test_recorder_drops_the_journal_of_a_demonstration_it_wrote_already(ros, launch, tmp_path):
    folder = tmp_path / "demos"
    document = pick_and_place(drill_pose(0.5, -0.3, 0.1)).to_document()
    Demonstration.from_document(document).save(folder / "demo_001.json")  # written, then killed
    (folder / ".in_progress.json").write_text(json.dumps(
        {"number": 1, "start": 0.0, "key_positions": document["key_positions"], "frames": document["frames"],
         "start_joint_positions": None}))
    recorder = launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={folder}")
    assert ros.spin_until(lambda: "which was written already" in recorder.output(), 20)
    assert sorted(p.name for p in folder.iterdir()) == [".lock", "demo_001.json"]
    publisher = Publisher(ros)
    publisher.wait_for_subscriber()
    wait_for_recorder(ros)
    assert ros.spin_until(lambda: call(ros, "start_demo").success, 20)  # once it sees the robot
    publisher.finger = float("nan")  # no usable finger joints: the gripper state is unknown
    ros.spin_for(0.1)
    refused = call(ros, "insert_here")
    assert not refused.success and "gripper state is unknown" in refused.message


def test_learner_publishes_the_model_the_cli_learns(ros, launch, tmp_path):
    for k, demo in enumerate(demo_set(5, 6)):
        demo.save(tmp_path / f"demo_{k + 1:03d}.json")
    models = []
    ros.node.create_subscription(String, "/kp_learner/model", models.append, LATCHED)
    learner = launch("kp_learner", "--ros-args", "-p", f"demo_dir:={tmp_path}")
    response = ros.call(Trigger, "/kp_learner/learn")
    assert response.success, response.message
    assert ros.spin_until(lambda: models, 20)
    files = sorted(str(p) for p in tmp_path.glob("demo_*.json"))
    cli = subprocess.run([str(Path(sys.executable).with_name("kp-promp")), "learn", *files, "-o",
                          str(tmp_path / "cli_model.json"), "--v-max", "0.15", "--a-max", "2", "--frames", "drill"],
                         capture_output=True, text=True, timeout=120)
    assert cli.returncode == 0, cli.stderr
    published = KPModel.from_json(models[-1].data)
    assert published.to_document() == KPModel.load(tmp_path / "cli_model.json").to_document()
    # an invalid demonstration: refused with the file and field, nothing new published
    broken = json.loads((tmp_path / "demo_002.json").read_text())
    broken["key_positions"][1]["orientation"] = [0, 0, 0, 3]
    (tmp_path / "demo_002.json").write_text(json.dumps(broken))
    count = len(models)
    response = ros.call(Trigger, "/kp_learner/learn")
    assert not response.success
    assert "demo_002.json" in response.message and "key_positions[1].orientation" in response.message
    ros.spin_for(0.3)
    assert len(models) == count
    assert learner.alive()


def test_learner_learns_on_finish_follows_the_drill_and_ignores_garbage(ros, launch, tmp_path):
    for k, demo in enumerate(demo_set(4, 6)):
        demo.save(tmp_path / f"demo_{k + 1:03d}.json")
    models, paths = [], []
    ros.node.create_subscription(String, "/kp_learner/model", models.append, LATCHED)
    ros.node.create_subscription(NavPath, "/kp_learner/mean_path", paths.append, LATCHED)
    events = ros.node.create_publisher(String, "/kp_recorder/events", RELIABLE)
    drill = ros.node.create_publisher(PoseStamped, "/drill/pose", RELIABLE)
    learner = launch("kp_learner", "--ros-args", "-p", f"demo_dir:={tmp_path}", "-p", "learn_on_finish:=true")
    assert ros.spin_until(lambda: events.get_subscription_count() > 0 and drill.get_subscription_count() > 0, 20)
    events.publish(String(data="{not json"))
    events.publish(String(data="[1, 2]"))
    events.publish(String(data=json.dumps({"event": "finish_demo", "ok": False})))
    assert ros.spin_until(lambda: "ignored a recorder event" in learner.output(), 10)
    ros.spin_for(0.3)
    assert not models  # garbage and a failed finish_demo learn nothing
    events.publish(String(data=json.dumps({"event": "finish_demo", "ok": True})))
    assert ros.spin_until(lambda: models and paths, 20)
    huge = json.loads((tmp_path / "demo_001.json").read_text())
    huge["key_positions"][0]["position"][0] = 10**400  # exact in JSON, no float: refused, the node lives on
    (tmp_path / "demo_009.json").write_text(json.dumps(huge))
    events.publish(String(data=json.dumps({"event": "finish_demo", "ok": True})))
    assert ros.spin_until(lambda: "demo_009.json: $.key_positions[0].position[0]: not a finite number"
                          in learner.output(), 20)
    (tmp_path / "demo_009.json").unlink()
    assert len(models) == 1 and learner.alive()

    def drill_pose(x, value=None):
        message = PoseStamped()
        message.header.frame_id = "panda_link0"
        message.header.stamp = ros.node.get_clock().now().to_msg()
        message.pose.position.x, message.pose.position.y = x, -0.3
        message.pose.orientation.w = 1.0 if value is None else value
        return message

    drill.publish(drill_pose(0.5, value=float("nan")))
    assert ros.spin_until(lambda: "ignored a pose of drill" in learner.output(), 10)
    ros.spin_for(1.05)  # warnings of one kind are throttled to one per second
    drill.publish(drill_pose(1e12))
    assert ros.spin_until(lambda: "/drill/pose is 1e+12 m from panda_link0, more than 5.0 m" in learner.output(), 10)
    count = len(paths)
    drill.publish(drill_pose(0.5))
    assert ros.spin_until(lambda: len(paths) > count, 10)
    before = np.array([[p.pose.position.x, p.pose.position.y] for p in paths[-1].poses])
    drill.publish(drill_pose(0.6))  # 10 cm along x: the grasp of the mean path follows it
    assert ros.spin_until(lambda: len(paths) > count + 1, 10)
    after = np.array([[p.pose.position.x, p.pose.position.y] for p in paths[-1].poses])
    assert len(after) == PARAMETERS_LEARNER["path_samples"][0]
    assert 0.05 < np.max(after[:, 0] - before[:, 0]) < 0.15
    assert learner.alive()


@pytest.mark.parametrize("module, name", [(recorder_node, "kp_recorder"), (learner_node, "kp_learner"),
                                          (controller_node, "kp_controller")])
def test_config_yaml_holds_the_code_defaults(module, name):
    document = yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / f"{name}.yaml").read_text())
    assert document[name]["ros__parameters"] == {k: v for k, (v, _) in module.PARAMETERS.items()}
