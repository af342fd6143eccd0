"""Behaviour pinned to recorded data: the committed bags of ``bags/`` replayed into the nodes.

``bags/teaching.mcap`` is a teaching session through the simulator's physics (the scripted
teacher calling the recorder's services), ``bags/teaching/`` the demonstrations the recorder
wrote and ``bags/model.json`` the model the learner published; ``bags/handover.mcap`` is the
controller's run of the handover in the lockstep sim. ``tools/make_bags.py`` regenerates them
(run it when a change of the method changes the model on purpose).
"""

import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from std_srvs.srv import Trigger

from kp_promp.demonstration import Demonstration, load_demonstrations
from kp_promp.model import KPModel, Regularization, learn
from kp_promp.ros.bag import read_messages
from kp_promp.ros.common import EVENT_LOG, LATCHED, RELIABLE, stamp_seconds
from kp_promp.ros.demo import run_events
from kp_promp.ros.replay import replay_cycles
from kp_promp.skill import ControllerGains
from kp_promp.transforms import Pose
from numerics import assert_documents_close, perturbed_by_ulps

BAGS = Path(__file__).resolve().parents[1] / "bags"
#: A replay is exact but for one freedom: in which cycle a camera pose arrives relative to the
#: joint states (they are different topics). A cycle that fuses a new pose one cycle earlier
#: or later than the recorded run commands differently, by at most about one torque-rate step
#: (1 Nm), and the rate limit carries that over the next few cycles; every other command must
#: equal the recorded one to within TORQUE_ROUNDING.
POSE_CYCLE_TOLERANCE = 1.5  # Nm
#: How far rounding travels through the controller: the same states moved by 4 ulps (what another
#: CPU or BLAS does to the numbers) change the commands of the whole handover by at most 4.4e-12 Nm
#: here (conditioning, orientation, joint-space composition and RNEA amplify a 1e-16 relative
#: error about a thousandfold; the state is not fed back, the stamps are exact).
#: 1e-9 Nm leaves a factor of 200 for other machines and is 1e-9 of the torque limits.
TORQUE_ROUNDING = 1e-9  # Nm


#: Relative tolerance of a learned model against the committed one. Learning is a chain of exact
#: steps (means, covariances, the exact rescaling of the durations onto the limits) after an SLSQP
#: optimum, so a model learned on another CPU differs from the committed one by a small multiple of
#: the rounding of each step: measured, 4e-15 relative in the durations against the committing
#: machine and 5e-15 of the largest covariance entry with every input moved by 4 ulps. 1e-9 leaves
#: five orders of magnitude for other machines, yet one key position moved by a micrometre (1e-6
#: of the workspace's scale, far below what the arm resolves) is caught: see below.
MODEL_RTOL = 1e-9


def committed_demonstrations():
    return load_demonstrations(sorted((BAGS / "teaching").glob("demo_*.json")))


def relearned_document(demonstrations, regularization=None):
    """The committed model's settings applied to ``demonstrations``, as a document."""
    committed = KPModel.load(BAGS / "model.json")
    regularization = regularization or Regularization(**json.loads((BAGS / "model.json").read_text())["regularization"])
    model = learn(demonstrations, committed.v_max, committed.a_max, frames=["drill"],
                  components=committed.n_components, regularization=regularization)
    document = model.to_document()
    document.pop("demonstrations")
    return document


def committed_document():
    document = KPModel.load(BAGS / "model.json").to_document()
    document.pop("demonstrations")
    return document


def perturbed_demonstration(demo: Demonstration, max_ulps: int, rng: np.random.Generator) -> Demonstration:
    """``demo`` with every key position and frame position moved by a few ulps."""
    keys = tuple(replace(k, pose=Pose(perturbed_by_ulps(k.pose.position, max_ulps, rng), k.pose.orientation))
                 for k in demo.key_poses)
    frames = {name: Pose(perturbed_by_ulps(pose.position, max_ulps, rng), pose.orientation)
              for name, pose in demo.frames.items()}
    return replace(demo, key_poses=keys, frames=frames)


def test_learning_from_the_committed_demonstrations_gives_the_committed_model():
    assert_documents_close(relearned_document(committed_demonstrations()), committed_document(), MODEL_RTOL)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_model_comparison_holds_when_the_inputs_move_by_a_few_ulps(seed):
    """What another CPU does to the recorded numbers must not fail the comparison above."""
    rng = np.random.default_rng(seed)
    demonstrations = [perturbed_demonstration(d, 4, rng) for d in committed_demonstrations()]
    assert_documents_close(relearned_document(demonstrations), committed_document(), MODEL_RTOL)


def test_the_model_comparison_catches_a_micrometre():
    """The tolerance is no blanket: one key position moved by 1 um makes a different model."""
    demonstrations = committed_demonstrations()
    first = demonstrations[0]
    moved = replace(first.key_poses[1], pose=Pose(first.key_poses[1].pose.position + [1e-6, 0.0, 0.0],
                                                  first.key_poses[1].pose.orientation))
    demonstrations[0] = replace(first, key_poses=(first.key_poses[0], moved, *first.key_poses[2:]))
    with pytest.raises(AssertionError):
        assert_documents_close(relearned_document(demonstrations), committed_document(), MODEL_RTOL)


def _teaching_segments() -> list[list[tuple[str, object]]]:
    """The teaching bag's states, poses and successful recorder events, one list per demonstration
    (from the messages before its start_demo to its finish_demo)."""
    segments, current = [], []
    for topic, message, _ in read_messages(BAGS / "teaching.mcap", ["/joint_states", "/drill/pose",
                                                                    "/kp_recorder/events"]):
        if topic == "/kp_recorder/events":
            event = json.loads(message.data)
            if not event["ok"]:
                continue
            message = event
        current.append((topic, message))
        if topic == "/kp_recorder/events" and message["event"] == "finish_demo":
            segments.append(current)
            current = []
    return segments


def test_replayed_teaching_session_reproduces_the_demonstrations(ros, launch, tmp_path):
    """Each demonstration's states, poses and service calls replayed to a real recorder. Before each
    insert_here the messages it used are published again as the latest; a loaded machine can still deliver
    the call before them (two topics), which the recorder's event shows: the harness then discards that
    demonstration and replays it again (the recorder used what it had, as it should)."""
    demo_dir = tmp_path / "demos"
    launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={demo_dir}")
    joints = ros.node.create_publisher(JointState, "/joint_states", RELIABLE)
    drill = ros.node.create_publisher(PoseStamped, "/drill/pose", RELIABLE)
    events = []
    ros.node.create_subscription(String, "/kp_recorder/events", lambda m: events.append(json.loads(m.data)),
                                 EVENT_LOG)
    assert ros.spin_until(lambda: joints.get_subscription_count() > 0 and drill.get_subscription_count() > 0, 20)

    def replay(segment) -> bool:
        """Replay one demonstration; False when an insert_here used other messages than the recorded one."""
        recent = {"/joint_states": {}, "/drill/pose": {}}
        last_state = None
        for topic, message in segment:
            if topic != "/kp_recorder/events":
                (joints if topic == "/joint_states" else drill).publish(message)
                last_state = message if topic == "/joint_states" else last_state
                # keyed as the recorder computes a stamp; the sim restarts its clock for every
                # demonstration, so only the latest message of a stamp counts
                recent[topic][message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec] = message
                continue
            if message["event"] == "insert_here":  # the recorder used the messages with these stamps
                used = [(joints, recent["/joint_states"][message["joint_state_stamp"]])]
                used += [(drill, recent["/drill/pose"][stamp]) for stamp in message.get("frame_stamps", {}).values()]
                for _ in range(10):  # make sure they are the latest ones when the call arrives
                    for publisher, used_message in used:
                        publisher.publish(used_message)
                    ros.spin_for(0.01)
            count = len(events)
            response = ros.call(Trigger, f"/kp_recorder/{message['event']}")
            deadline = time.monotonic() + 20.0
            while (message["event"] == "start_demo" and "no joint state received yet" in response.message
                   and time.monotonic() < deadline):  # the published states are not in yet: send the latest again
                joints.publish(last_state)
                ros.spin_for(0.05)
                response = ros.call(Trigger, "/kp_recorder/start_demo")
            assert response.success, f"{message['event']}: {response.message}"
            if message["event"] == "insert_here":
                assert ros.spin_until(lambda: len(events) > count, 30), "no insert_here event"
                got = events[-1]
                if (got["joint_state_stamp"] != message["joint_state_stamp"]
                        or got.get("frame_stamps", {}) != message.get("frame_stamps", {})):
                    assert ros.call(Trigger, "/kp_recorder/discard_demo").success
                    return False
        return True

    for segment in _teaching_segments():
        assert any(replay(segment) for _ in range(3)), "three replays of a demonstration used other messages"
    replayed = sorted(demo_dir.glob("demo_*.json"))
    committed = committed_demonstrations()
    assert [p.name for p in replayed] == [Path(d.source).name for d in committed]
    for path, original in zip(replayed, committed):
        demo = Demonstration.load(path)
        np.testing.assert_allclose(demo.key_positions, original.key_positions, rtol=0, atol=1e-9)
        np.testing.assert_allclose(demo.key_orientations, original.key_orientations, rtol=0, atol=1e-9)
        assert demo.gripper == original.gripper
        np.testing.assert_array_equal(demo.frames["drill"].position, original.frames["drill"].position)
        np.testing.assert_array_equal(demo.start_joint_positions, original.start_joint_positions)


def recorded_control_run():
    """Joint states and drill poses (in log order), and the commands of the committed run."""
    stream, commands = [], []
    for topic, message, _ in read_messages(BAGS / "handover.mcap", ["/joint_states", "/drill/pose",
                                                                    "/effort_controller/commands"]):
        if topic == "/effort_controller/commands":
            commands.append(np.array(message.data))
        else:
            stream.append((topic, message))
    return stream, commands


def run_start() -> float:
    """The stamp of the state the committed run started from (its ``started`` event)."""
    events = run_events([json.loads(m.data) for _, m, _ in read_messages(BAGS / "handover.mcap",
                                                                         ["/kp_controller/events"])])
    return events[0]["stamp"]


def commands_in_process(stream, perturb=None) -> np.ndarray:
    """The handover's commands (n, 7) from the core alone, fed as the node feeds it (kp_promp.ros.replay), each
    cycle's ``q`` and ``dq`` passed through ``perturb`` first."""
    cycles = replay_cycles(stream, KPModel.load(BAGS / "model.json"), run_start(), ControllerGains(payload_mass=1.0),
                           perturb=perturb)
    return np.array([result.torque for _, result in cycles])


@pytest.fixture(scope="module")
def exact_commands():
    """The committed run's stream and its commands from the core, unperturbed (the same for every seed)."""
    stream, _ = recorded_control_run()
    return stream, commands_in_process(stream)


@pytest.mark.parametrize("seed", [0, 1])
def test_rounding_travels_through_the_controller_less_than_the_command_tolerance(exact_commands, seed):
    """What another CPU does to the states (4 ulps) moves no command by TORQUE_ROUNDING."""
    stream, exact = exact_commands
    rng = np.random.default_rng(seed)
    perturbed = commands_in_process(stream, lambda values: perturbed_by_ulps(values, 4, rng))
    assert exact.shape == perturbed.shape and len(exact) > 7000
    difference = np.abs(perturbed - exact).max()
    assert 0.0 < difference < TORQUE_ROUNDING, f"4 ulps moved a command by {difference:.3g} Nm"


@pytest.mark.timeout(300)
def test_replayed_control_run_reproduces_the_commands(ros, launch):
    # this process feeds the states one by one: a pause of it on a loaded machine is no stale robot,
    # so the watchdog waits longer than any such pause (stamps stay 1 ms apart, far below it)
    controller = launch("kp_controller", "--ros-args", "-p", "payload_mass:=1.0", "-p", "joint_state_timeout:=10.0",
                        "-p", "start_state_timeout:=10.0")
    model = ros.node.create_publisher(String, "/kp_learner/model", LATCHED)
    model.publish(String(data=(BAGS / "model.json").read_text()))
    joints = ros.node.create_publisher(JointState, "/joint_states", RELIABLE)
    drill = ros.node.create_publisher(PoseStamped, "/drill/pose", RELIABLE)
    commands = []
    ros.node.create_subscription(Float64MultiArray, "/effort_controller/commands",
                                 lambda m: commands.append(np.array(m.data)), RELIABLE)
    assert ros.spin_until(lambda: joints.get_subscription_count() > 0 and drill.get_subscription_count() > 0, 20)
    assert ros.spin_until(lambda: "model received" in controller.output(), 20)
    stream, recorded = recorded_control_run()
    previous_stamp, started, reset, pose_cycles = None, False, False, set()
    start = run_start()
    for topic, message in stream:
        if topic == "/drill/pose":
            drill.publish(message)
            pose_cycles.add(len(commands))
            continue
        stamp = (message.header.stamp.sec, message.header.stamp.nanosec)
        if reset and not started:  # the run began once the first state and pose were in: start now
            count = len(commands)
            # the state goes to the controller's joint-state thread, the call to its executor: a start can
            # overtake the state it was meant to follow, and is then refused for want of one (asked again)
            answers = []
            assert ros.spin_until(lambda: answers.append(ros.call(Trigger, "/kp_controller/start")) or
                                  "no joint state received" not in answers[-1].message, 10), answers[-1].message
            assert answers[-1].success, answers[-1].message
            assert ros.spin_until(lambda: len(commands) > count, 10), "no command on ~/start"
            started = True
        reset = reset or stamp_seconds(message.header) == start
        if stamp == previous_stamp or not reset:
            continue  # a republished state (answered once), or one from before the sim's reset
        previous_stamp = stamp
        count = len(commands)
        joints.publish(message)
        if started:
            assert ros.spin_until(lambda: len(commands) > count, 10), f"no command for the state at {stamp}"
    n = len(commands)
    assert n > 7000
    difference = np.abs(np.array(commands) - np.array(recorded[:n])).max(axis=1)
    differing = np.flatnonzero(difference > TORQUE_ROUNDING)
    # a pose fused a cycle off changes that command and, through the torque-rate limit, a few after
    near_pose = [k for k in differing if any(k - lag in pose_cycles for lag in range(-2, 11))]
    assert len(near_pose) == len(differing), "a command differs away from any camera pose"
    assert len(differing) < 0.05 * n and difference.max() < POSE_CYCLE_TOLERANCE, \
        f"{len(differing)} of {n} commands differ, by up to {difference.max():.3f} Nm"
