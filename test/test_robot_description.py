"""Another arm's names and URDF in the nodes: joint_prefix, robot_description (parameter or topic)."""

import json

import numpy as np
import yaml
from geometry_msgs.msg import PoseArray, PoseStamped
from nav_msgs.msg import Path as PathMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger

from kp_promp.demonstration import Demonstration
from kp_promp.robot import READY_CONFIGURATION, FrankaNames, PandaModel
from kp_promp.ros.common import LATCHED, RELIABLE
from test_robot import fr3_urdf

FR3 = FrankaNames("fr3")
KEYS = [READY_CONFIGURATION, READY_CONFIGURATION + [0.3, 0.2, 0.0, 0.3, 0.0, -0.2, 0.1]]


class Fr3Robot:
    """Joint states with franka_ros2's FR3 names and a drill pose in fr3_link0, from the test node."""

    def __init__(self, ros):
        self.q = READY_CONFIGURATION.copy()
        self.drill_x = 0.5
        self.published: dict[float, np.ndarray] = {}  # stamp (s) -> the q published with it
        self.joints = ros.node.create_publisher(JointState, "/joint_states", RELIABLE)
        self.drill = ros.node.create_publisher(PoseStamped, "/drill/pose", RELIABLE)
        self.ros = ros
        ros.node.create_timer(0.005, self.publish)

    def publish(self):
        stamp = self.ros.node.get_clock().now().to_msg()
        state = JointState(name=list(FR3.joint_names), position=[*map(float, self.q), 0.04, 0.04])
        state.header.stamp = stamp
        self.published[stamp.sec + 1e-9 * stamp.nanosec] = self.q.copy()
        self.joints.publish(state)
        pose = PoseStamped()
        pose.header.frame_id, pose.header.stamp = FR3.base_frame, stamp
        pose.pose.position.x, pose.pose.orientation.w = self.drill_x, 1.0
        self.drill.publish(pose)


def teach(ros, robot):
    """Key positions at KEYS; the answers of insert_here (which state each used: its event says)."""
    assert ros.spin_until(lambda: ros.call(Trigger, "/kp_recorder/start_demo").success, 20)  # once it sees the robot
    answers = []
    for q in KEYS:
        robot.q = q
        answers.append(ros.call(Trigger, "/kp_recorder/insert_here"))
    return answers


def test_recorder_with_the_fr3_prefix_and_its_urdf_as_a_parameter(ros, launch, tmp_path):
    params = tmp_path / "fr3.yaml"
    params.write_text(yaml.safe_dump({"kp_recorder": {"ros__parameters": {
        "demo_dir": str(tmp_path / "demos"), "joint_prefix": "fr3", "robot_description": fr3_urdf()}}}))
    recorder = launch("kp_recorder", "--ros-args", "--params-file", str(params))
    events = []
    ros.node.create_subscription(String, "/kp_recorder/events", lambda m: events.append(json.loads(m.data)),
                                 RELIABLE)
    keys = []
    ros.node.create_subscription(PoseArray, "/kp_recorder/key_positions", keys.append, LATCHED)
    robot = Fr3Robot(ros)
    assert ros.spin_until(lambda: robot.joints.get_subscription_count() > 0, 20), recorder.output()
    answers = teach(ros, robot)
    assert all(a.success for a in answers), [a.message for a in answers]
    finished = ros.call(Trigger, "/kp_recorder/finish_demo")
    assert finished.success, finished.message
    demo = Demonstration.load(tmp_path / "demos" / "demo_001.json")
    model = PandaModel(urdf=fr3_urdf(), names=FR3)
    assert ros.spin_until(lambda: sum(e["event"] == "finish_demo" for e in events) == 1, 10)
    used = [robot.published[e["joint_state_stamp"]] for e in events if e["event"] == "insert_here"]
    assert len(used) == len(demo.key_poses) == len(KEYS)
    for key, q in zip(demo.key_poses, used):  # the forward kinematics of the FR3 state each insert used
        np.testing.assert_allclose(key.pose.position, model.forward_kinematics(q)[0], atol=1e-9)
    np.testing.assert_allclose(demo.frames["drill"].position, [0.5, 0.0, 0.0])
    assert keys and {m.header.frame_id for m in keys} == {FR3.base_frame}
    # a second demonstration, then the learner of an FR3: poses and mean path in fr3_link0
    assert all(a.success for a in teach(ros, robot)) and ros.call(Trigger, "/kp_recorder/finish_demo").success
    paths = []
    ros.node.create_subscription(PathMsg, "/kp_learner/mean_path", paths.append, LATCHED)
    learner = launch("kp_learner", "--ros-args", "-p", f"demo_dir:={tmp_path / 'demos'}", "-p", "joint_prefix:=fr3")
    assert ros.spin_until(lambda: ros.call(Trigger, "/kp_learner/learn").success, 20), learner.output()
    assert ros.spin_until(lambda: paths, 10) and paths[-1].header.frame_id == FR3.base_frame
    robot.drill_x = 0.6  # a drill pose in fr3_link0 that moved: the learner takes it and updates the path
    assert ros.spin_until(lambda: len(paths) > 1, 10), learner.output()
    assert paths[-1].header.frame_id == FR3.base_frame and "ignored a pose" not in learner.output()


def test_an_fr3_recorder_waits_for_robot_description_and_refuses_a_bad_one(ros, launch, tmp_path):
    recorder = launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={tmp_path}", "-p", "joint_prefix:=fr3")
    events = []
    ros.node.create_subscription(String, "/kp_recorder/events", lambda m: events.append(json.loads(m.data)),
                                 RELIABLE)
    robot = Fr3Robot(ros)
    assert ros.spin_until(lambda: robot.joints.get_subscription_count() > 0, 20), recorder.output()
    assert ros.spin_until(lambda: ros.call(Trigger, "/kp_recorder/start_demo").success, 20)  # once it sees the robot
    refused = ros.call(Trigger, "/kp_recorder/insert_here")
    assert not refused.success and "waiting for a URDF on /robot_description" in refused.message
    description = ros.node.create_publisher(String, "/robot_description", LATCHED)
    description.publish(String(data="<robot name='broken'>"))
    assert ros.spin_until(lambda: "ignored a robot_description" in recorder.output(), 20)
    description.publish(String(data=fr3_urdf()))
    assert ros.spin_until(lambda: "robot model from robot_description" in recorder.output(), 20)
    answer = ros.call(Trigger, "/kp_recorder/insert_here")
    assert answer.success, answer.message
    assert recorder.alive()


def test_a_description_that_does_not_fit_stops_the_recorder_with_a_message(launch, tmp_path):
    recorder = launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={tmp_path}", "-p", "ee_frame:=tool0")
    assert recorder.popen.wait(60) == 2
    assert "configuration error" in recorder.output() and "Traceback" not in recorder.output()


def test_controller_runs_an_fr3_from_robot_description_and_refuses_to_start_without_one(ros, launch, tmp_path):
    from std_msgs.msg import Float64MultiArray
    from synthetic import demo_set

    from kp_promp.model import learn
    controller = launch("kp_controller", "--ros-args", "-p", "joint_prefix:=fr3", "-p", "joint_state_timeout:=2.0")
    commands = []
    ros.node.create_subscription(Float64MultiArray, "/effort_controller/commands",
                                 lambda m: commands.append(m.data), RELIABLE)
    robot = Fr3Robot(ros)
    model = ros.node.create_publisher(String, "/kp_learner/model", LATCHED)
    model.publish(String(data=learn(demo_set(3, 6), 0.15, 2.0).to_json()))
    assert ros.spin_until(lambda: "model received" in controller.output()
                          and robot.joints.get_subscription_count() > 0, 30), controller.output()
    refused = ros.call(Trigger, "/kp_controller/start")
    assert not refused.success and "waiting for a URDF on /robot_description" in refused.message
    description = ros.node.create_publisher(String, "/robot_description", LATCHED)
    description.publish(String(data=fr3_urdf()))
    assert ros.spin_until(lambda: "robot model from robot_description" in controller.output(), 20)
    # the start needs a joint state and a pose of this moment: asked until it has them (a loaded machine)
    answers = []
    assert ros.spin_until(lambda: answers.append(ros.call(Trigger, "/kp_controller/start")) or answers[-1].success,
                          20), answers[-1].message
    assert ros.spin_until(lambda: len(commands) > 50, 20), controller.output()[-3000:]
    assert ros.call(Trigger, "/kp_controller/stop").success
    assert controller.alive()
