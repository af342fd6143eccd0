"""The task context over DDS, every node a process: recorded from ``/plate/pose``, learned, conditioned on live.

The test process plays the robot (joint states at the configurations it is taught in, held still
while the controller runs: its commands are not applied) and the camera on the plate
(``/plate/pose``): both are inputs of the nodes under test. Waiting is on events and messages.
"""

import json

import numpy as np
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from std_srvs.srv import Trigger
from test_nodes import call, wait_for_recorder

from kp_promp.demonstration import load_demonstrations
from kp_promp.model import KPModel
from kp_promp.robot import JOINT_NAMES, READY_CONFIGURATION, PandaModel
from kp_promp.ros.common import LATCHED, RELIABLE
from kp_promp.skill import SkillController

CONTEXT = ("plate.x", "plate.y")
#: Per demonstration the turn of joint 1 at the second and third key positions (the plate follows it).
TURNS = (-0.3, -0.1, 0.1, 0.3)
REACH = np.array([0.0, 0.3, 0.0, 0.2, 0.0, -0.1, 0.0])
LOWER = np.array([0.0, 0.15, 0.0, 0.1, 0.0, -0.1, 0.0])
PLATE_AHEAD = np.array([0.10, 0.0])  # the plate, 10 cm ahead (in x) of the second key position


class Scene:
    """Joint states of the arm at ``q`` and the plate's pose at ``plate`` (x, y), one of each every 5 ms."""

    def __init__(self, ros):
        self.ros, self.q, self.plate, self.camera_on = ros, READY_CONFIGURATION.copy(), np.array([0.5, 0.0]), True
        self.joint_pub = ros.node.create_publisher(JointState, "/joint_states", RELIABLE)
        self.plate_pub = ros.node.create_publisher(PoseStamped, "/plate/pose", RELIABLE)
        self.plate_stamps = []  # (stamp, plate x, y) of every plate pose sent
        self.timer = ros.node.create_timer(0.005, self.publish)

    def publish(self):
        stamp = self.ros.node.get_clock().now().to_msg()
        message = JointState(name=list(JOINT_NAMES))
        message.header.stamp = stamp
        message.position = [*map(float, self.q), 0.04, 0.04]
        message.velocity = [0.0] * 9
        self.joint_pub.publish(message)
        if not self.camera_on:
            return
        pose = PoseStamped()
        pose.header.frame_id, pose.header.stamp = "panda_link0", stamp
        pose.pose.position.x, pose.pose.position.y = float(self.plate[0]), float(self.plate[1])
        pose.pose.orientation.w = 1.0
        self.plate_pub.publish(pose)
        self.plate_stamps.append((stamp.sec + 1e-9 * stamp.nanosec, *self.plate))


def teach_plate_demonstrations(ros, scene):
    """Four demonstrations, the plate 10 cm ahead of the second key position of each."""
    robot = PandaModel()
    plates = []
    for turn in TURNS:
        reach = READY_CONFIGURATION + REACH + [turn, 0, 0, 0, 0, 0, 0]
        plate = robot.forward_kinematics(reach)[0][:2] + PLATE_AHEAD
        plates.append(plate)
        scene.plate, scene.q = plate, READY_CONFIGURATION.copy()
        assert ros.spin_until(lambda: call(ros, "start_demo").success, 20)
        for q in (READY_CONFIGURATION, reach, reach + LOWER):
            scene.q = q
            ros.spin_for(0.1)  # a few joint states at the new configuration
            response = call(ros, "insert_here")
            assert response.success, response.message
            scene.plate = plate + [0.03, 0.0]  # pushed: the context is the plate where the motion began
        assert call(ros, "finish_demo").success
    return plates


def test_context_is_recorded_learned_and_conditioned_on_live(ros, launch, tmp_path):
    demo_dir = tmp_path / "demos"
    recorder = launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={demo_dir}", "-p", "frames:=['']",
                      "-p", "context:=[plate.x, plate.y]")
    events = []
    ros.node.create_subscription(String, "/kp_recorder/events", lambda m: events.append(json.loads(m.data)), RELIABLE)
    scene = Scene(ros)
    scene.camera_on = False  # (from the first message on)
    wait_for_recorder(ros)
    assert ros.spin_until(lambda: scene.plate_pub.get_subscription_count() > 0, 20)
    # no plate pose: the first key position (which takes the context) is refused, the demonstration kept
    assert ros.spin_until(lambda: call(ros, "start_demo").success, 20)
    refused = call(ros, "insert_here")
    assert not refused.success and refused.message == "no pose of 'plate' received yet on /plate/pose"
    # a non-finite plate pose is ignored (warned about): still none
    scene.plate, scene.camera_on = np.array([np.nan, 0.0]), True
    assert ros.spin_until(lambda: "ignored a pose of plate" in recorder.output(), 10), recorder.output()
    assert call(ros, "insert_here").message == refused.message
    assert call(ros, "discard_demo").success

    plates = teach_plate_demonstrations(ros, scene)
    demos = load_demonstrations(sorted(demo_dir.glob("demo_*.json")))
    assert len(demos) == 4
    for demo, plate in zip(demos, plates):
        assert demo.context_names == CONTEXT and demo.frames == {}
        np.testing.assert_array_equal(demo.context, plate)  # float64 through CDR: exact
    first_keys = [e for e in events if e["event"] == "insert_here" and e["ok"] and e["key_positions"] == 1]
    assert [e["context"] for e in first_keys] == [p.tolist() for p in plates]
    assert all(set(e["context_stamps"]) == {"plate"} for e in first_keys)
    recorder.stop()

    # the learner passes the names on to the model
    launch("kp_learner", "--ros-args", "-p", f"demo_dir:={demo_dir}", "-p", "frames:=['']", "-p", "v_max:=[0.04]")
    models = []
    ros.node.create_subscription(String, "/kp_learner/model", models.append, LATCHED)
    assert ros.spin_until(lambda: ros.call(Trigger, "/kp_learner/learn").success, 30)
    assert ros.spin_until(lambda: models, 20)
    model = KPModel.from_json(models[-1].data)
    assert model.context_names == CONTEXT and model.context_dim == 2 and model.frames == ("base",)

    # the controller reads plate.x, plate.y from /plate/pose and conditions on them live (eq. 5)
    scene.camera_on = False  # without a plate pose no context: the run refuses to start
    controller = launch("kp_controller", "--ros-args", "-p", "frames:=[plate]", "-p", "pose_filter_time_constant:=0.0",
                        "-p", "reference_divider:=1", "-p", "joint_state_timeout:=2.0")
    run_events, references = [], []
    ros.node.create_subscription(String, "/kp_controller/events", lambda m: run_events.append(json.loads(m.data)),
                                 RELIABLE)
    ros.node.create_subscription(PoseStamped, "/kp_controller/reference", references.append, RELIABLE)
    assert ros.spin_until(lambda: "model received" in controller.output(), 30), controller.output()
    s1, s2 = np.array([0.55, -0.05]), np.array([0.60, 0.03])
    scene.q, scene.plate = READY_CONFIGURATION.copy(), s1
    assert ros.spin_until(lambda: ros.call(Trigger, "/kp_controller/start").message
                          == "not started: no pose of plate received on /plate/pose", 20)
    scene.camera_on = True
    assert ros.spin_until(lambda: ros.call(Trigger, "/kp_controller/start").success, 20), controller.output()
    started = next(e for e in run_events if e["event"] == "started")
    assert started["context"] == s1.tolist() and started["component"] == 0
    assert model.timing.total > 3.0  # long enough for what follows (the test's 200 Hz may run slower under load)
    assert ros.spin_until(lambda: len(references) >= 60, 20)
    moved_at = ros.node.get_clock().now().nanoseconds * 1e-9
    scene.plate = s2
    assert ros.spin_until(lambda: len(references) >= 160, 20), (run_events, controller.output())
    # the camera stops: the context is kept and reported stale once, the run goes on
    scene.camera_on = False
    assert ros.spin_until(lambda: any(e["event"] == "stale_pose" for e in run_events), 20)
    (stale,) = [e for e in run_events if e["event"] == "stale_pose"]
    assert stale["frame"] == "plate" and stale["context"] == list(CONTEXT)
    ros.call(Trigger, "/kp_controller/stop")

    # every reference is the model's mean (eq. 5, conditioned on the start state as the node does) for s1,
    # up to a few cycles after the plate moved, and for s2 from then on
    expected = {}
    for name, s in (("s1", s1), ("s2", s2)):
        skill = SkillController(model)
        skill.start(READY_CONFIGURATION, np.zeros(7), {}, s)
        expected[name] = skill.weights.mean
    t0 = started["stamp"]
    labels = []
    for message in references:
        stamp = message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec
        if stamp > moved_at + 1.0:
            break
        rows = model.basis.expand(model.basis.rows(np.array([0.001 + stamp - t0])))[0]
        position = message.pose.position
        reference = np.array([position.x, position.y, position.z])
        errors = {name: np.linalg.norm(reference - rows @ w) for name, w in expected.items()}
        match = [name for name, error in errors.items() if error < 1e-6]
        assert match, (stamp - t0, errors)
        if len(match) == 1:  # (right after the start both plans are at the start position still)
            labels.append((stamp, match[0]))
        else:
            assert stamp < moved_at, (stamp - t0, errors)
    switch = next(k for k, (_, label) in enumerate(labels) if label == "s2")
    assert all(label == "s1" for _, label in labels[:switch]) and all(label == "s2" for _, label in labels[switch:])
    # the first reference for s2 comes within a few cycles of the first moved plate pose: the pose callback
    # fuses, the next cycle runs on it; the cycles between are those the executor took before the pose
    # (its joint state and the pose are stamped alike but travel on two topics)
    first_moved = min(stamp for stamp, x, _ in scene.plate_stamps if x == s2[0])
    late = [stamp for stamp, _ in labels[:switch] if stamp >= first_moved]
    assert len(late) <= 10, (len(late), labels[switch][0] - first_moved)
    assert len(labels) - switch > 50
    assert controller.alive(), controller.output()


def test_a_restarted_recorder_keeps_the_context_of_the_demonstration_in_progress(ros, launch, tmp_path):
    arguments = ("--ros-args", "-p", f"demo_dir:={tmp_path}", "-p", "frames:=['']", "-p", "context:=[plate.y]")
    recorder = launch("kp_recorder", *arguments)
    scene = Scene(ros)
    scene.plate = np.array([0.5, 0.07])
    wait_for_recorder(ros)
    assert ros.spin_until(lambda: call(ros, "start_demo").success, 20)
    assert ros.spin_until(lambda: call(ros, "insert_here").success, 20)
    recorder.kill()  # the journal holds the first key position and its context
    scene.plate = np.array([0.5, -0.2])  # moved since: the demonstration's context stays the first one
    restarted = launch("kp_recorder", *arguments)
    wait_for_recorder(ros)
    assert ros.spin_until(lambda: "restored an unfinished demonstration" in restarted.output(), 20)
    scene.q = READY_CONFIGURATION + REACH
    ros.spin_for(0.1)
    assert call(ros, "insert_here").success
    assert call(ros, "finish_demo").success
    (demo,) = load_demonstrations(sorted(tmp_path.glob("demo_*.json")))
    assert demo.context_names == ("plate.y",) and demo.context.tolist() == [0.07]
