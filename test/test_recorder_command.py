"""The recorder's ``~/command`` topic, ``kp-promp teach`` in a pseudo-terminal, and the teacher/recorder race.

Every node runs as its console script over real DDS; the test waits on events, never on fixed sleeps.
"""

import json
import os
import select
import subprocess

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray, WrenchStamped
from ros_testing import VENV_BIN
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from test_nodes import CONFIGURATIONS, FINGERS, Publisher, call, wait_for_recorder

from kp_promp.demonstration import Demonstration
from kp_promp.ros.common import LATCHED, RELIABLE
from kp_promp.ros.recorder import parse_command


class Events:
    """The recorder's ``~/events``, decoded."""

    def __init__(self, ros, topic="/kp_recorder/events"):
        self.items: list[dict] = []
        self.subscription = ros.node.create_subscription(String, topic, self._on_event, RELIABLE)

    def _on_event(self, message):
        self.items.append(json.loads(message.data))

    def of(self, name):
        return [e for e in self.items if e["event"] == name]


@pytest.mark.parametrize("text, service", [
    ("start", "start_demo"), ("  Start ", "start_demo"), ("START_DEMO", "start_demo"),
    ("insert here", "insert_here"), ("Insert  Here", "insert_here"), ("insert_here", "insert_here"),
    ("insert-here", "insert_here"), ("Insert here.", "insert_here"), ("finish", "finish_demo"),
    ("Discard!", "discard_demo"), ("insert there", None), ("", None), ("start finish", None)])
def test_commands_forgive_case_and_spacing(text, service):
    assert parse_command(text) == service


def test_command_topic_drives_the_recorder_as_its_services_do(ros, launch, tmp_path):
    recorder = launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={tmp_path}")
    events = Events(ros)
    command = ros.node.create_publisher(String, "/kp_recorder/command", RELIABLE)
    wait_for_recorder(ros)
    assert ros.spin_until(lambda: command.get_subscription_count() > 0 and events.subscription.get_publisher_count())

    def say(text, count=1):
        """Publish a command; the events it caused (``count`` of them)."""
        before = len(events.items)
        command.publish(String(data=text))
        assert ros.spin_until(lambda: len(events.items) >= before + count, 10), f"no event for {text!r}"
        return events.items[before:]

    # no joint state yet: start_demo is refused at once, by the service and by the command alike
    refused = call(ros, "start_demo")
    assert not refused.success and refused.message == "no joint state received yet on /joint_states"
    (event,) = say("Start")
    assert event["event"] == "start_demo" and event["ok"] is False and event["message"] == refused.message
    publisher = Publisher(ros)
    publisher.wait_for_subscriber()
    assert ros.spin_until(lambda: say("  START ")[0]["ok"], 10)  # once the first joint state is in
    assert events.items[-1]["message"] == "demonstration 1 started"
    for k, (q, finger, text) in enumerate(zip(CONFIGURATIONS, FINGERS, ["insert here", "Insert  Here", "insert_here",
                                                                        "insert-here", "INSERT HERE."])):
        publisher.q, publisher.finger = q, finger
        ros.spin_for(0.1)  # paces the states at the new configuration
        (event,) = say(text)
        assert event["ok"] is True and event["key_positions"] == k + 1, event
    # the same event as the service answers with, field for field
    by_service = call(ros, "insert_here")
    assert ros.spin_until(lambda: len(events.of("insert_here")) == 6)
    from_command, from_service = events.of("insert_here")[-2:]
    assert set(from_command) == set(from_service) == {"event", "ok", "message", "demo", "key_positions", "stamp",
                                                      "joint_state_stamp"}  # (no frames once the gripper closed)
    assert set(events.of("insert_here")[0]) == set(from_service) | {"frame_stamps"}
    assert from_service["message"] == by_service.message and from_service["key_positions"] == 6
    # anything else: refused with the reason, the recorder carries on
    (unknown,) = say("insert there")
    assert unknown["event"] == "command" and unknown["ok"] is False and unknown["command"] == "insert there"
    assert "unknown command 'insert there'" in unknown["message"] and unknown["key_positions"] == 6
    assert ros.spin_until(lambda: "~/command: unknown command 'insert there'" in recorder.output(), 10)
    (long,) = say("x" * 10_000)
    assert long["ok"] is False and len(long["command"]) == 80
    (discarded,) = say("discard")
    assert discarded["ok"] is True and "6 key positions" in discarded["message"]
    say("start")
    for q in CONFIGURATIONS[:2]:
        publisher.q = q
        ros.spin_for(0.1)
        assert say("insert here")[0]["ok"]
    (finished,) = say("Finish")
    assert finished["ok"] is True and "demo_001.json" in finished["message"]
    assert len(Demonstration.load(tmp_path / "demo_001.json").key_poses) == 2
    assert recorder.alive()


class Screen:
    """What a program running in a pseudo-terminal has written, read without blocking."""

    def __init__(self, fd):
        self.fd, self.text = fd, ""

    def read(self) -> str:
        while select.select([self.fd], [], [], 0)[0]:
            try:
                data = os.read(self.fd, 65536)
            except OSError:  # EIO: the program closed the terminal
                break
            if not data:
                break
            self.text += data.decode(errors="replace")
        return self.text

    def shows(self, text) -> bool:
        return text in self.read()


def test_teach_front_end_in_a_terminal_records_key_positions(ros, launch, tmp_path):
    launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={tmp_path}")
    keys = []
    ros.node.create_subscription(PoseArray, "/kp_recorder/key_positions", keys.append, LATCHED)
    publisher = Publisher(ros)
    publisher.wait_for_subscriber()
    wait_for_recorder(ros)
    master, slave = os.openpty()
    teach = subprocess.Popen([str(VENV_BIN / "kp-promp"), "teach"], stdin=slave, stdout=slave, stderr=slave,
                             start_new_session=True)
    os.close(slave)
    screen = Screen(master)
    try:
        # the front end is up once the recorder's latched key positions are on its screen
        assert ros.spin_until(lambda: screen.shows("key positions: 0"), 30), screen.read()
        assert "recorder /kp_recorder" in screen.text and "s start, i insert here" in screen.text
        os.write(master, b"s")
        assert ros.spin_until(lambda: screen.shows("start_demo ok: demonstration 1 started"), 15), screen.read()
        for k, (q, finger) in enumerate(zip(CONFIGURATIONS[:3], FINGERS[:3])):
            publisher.q, publisher.finger = q, finger
            ros.spin_for(0.1)  # paces the states at the new configuration
            os.write(master, b"i")
            assert ros.spin_until(lambda: screen.shows(f"key positions: {k + 1} |"), 15), screen.read()
        assert ros.spin_until(lambda: len(keys[-1].poses) == 3, 10)  # the screen counts what the recorder holds
        os.write(master, b"x")  # not a command key: nothing happens
        os.write(master, b"f")
        assert ros.spin_until(lambda: screen.shows("finish_demo ok: wrote"), 15), screen.read()
        assert len(Demonstration.load(tmp_path / "demo_001.json").key_poses) == 3
        os.write(master, b"d")  # nothing to discard: the recorder's reason is shown
        assert ros.spin_until(lambda: screen.shows("discard_demo FAILED: no demonstration in progress"), 15)
        os.write(master, b"q")
        assert ros.spin_until(lambda: teach.poll() is not None, 15), screen.read()
        assert teach.returncode == 0 and "Traceback" not in screen.read()
    finally:
        if teach.poll() is None:
            teach.kill()
            teach.wait(5)
        os.close(master)


def test_teacher_waits_until_the_recorder_has_joint_states(ros, launch, tmp_path):
    """The race seen under load: a recorder up, but without a joint state yet, when the teacher starts.

    The recorder's joint states are relayed by the test, and only after it has refused start_demo
    a few times: meanwhile the teacher must not touch the arm (no hand wrench), so the lockstep sim's
    time stands still; then the demonstration is taught in full.
    """
    launch("sim_bridge", "--ros-args", "-p", "mode:=lockstep")
    launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={tmp_path}", "-r", "joint_states:=gated/joint_states")
    events, wrenches, stamps = Events(ros), [], []
    gate = ros.node.create_publisher(JointState, "/gated/joint_states", RELIABLE)
    relay = {"open": False, "count": 0}

    def on_state(message):
        stamps.append(message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec)
        relay["count"] += 1
        if relay["open"] and relay["count"] % 5 == 0:  # 200 Hz of the sim's 1 kHz is fresh enough
            gate.publish(message)

    ros.node.create_subscription(JointState, "/joint_states", on_state, RELIABLE)
    ros.node.create_subscription(WrenchStamped, "/sim/hand_wrench",
                                 lambda m: wrenches.append(len(events.of("start_demo"))), RELIABLE)
    wait_for_recorder(ros)
    assert ros.spin_until(lambda: stamps and gate.get_subscription_count() > 0, 20)
    teacher = launch("sim_teacher", "--ros-args", "-p", "scenarios:=[demo5]", "-p", "style.speed:=0.3",
                     "-p", "style.dwell:=[0.2, 0.3]", "-p", "style.hesitation_probability:=0.0",
                     "-p", "style.correction_probability:=0.0", "-p", "service_timeout:=30.0")
    assert ros.spin_until(lambda: len(events.of("start_demo")) >= 3, 30), teacher.output()
    refusals = events.of("start_demo")
    assert all(not e["ok"] and "no joint state received yet" in e["message"] for e in refusals)
    assert not wrenches, "the hand moved the arm before the recorder had accepted start_demo"
    frozen = len(stamps)
    assert ros.spin_until(lambda: len(stamps) > frozen, 5)  # the waiting sim republishes its state ...
    # ... at the same time: the teacher's reset ran the clock on by one period (0.001 s), no step did
    assert len(set(stamps[frozen - 1:])) == 1 and max(stamps) <= 0.001 + 1e-12, \
        "the lockstep sim's time ran while the teacher waited"
    relay["open"] = True
    assert ros.spin_until(lambda: any(e["ok"] for e in events.of("start_demo")), 20), teacher.output()
    accepted = len(events.of("start_demo"))
    # 300 s: a hang guard (the whole test takes about 30 s at load 2; the teaching ran past 120 s at load 8-11)
    assert ros.spin_until(lambda: events.of("finish_demo"), 300), teacher.output()
    assert events.of("finish_demo")[-1]["ok"], events.items[-1]
    assert wrenches and min(wrenches) >= accepted  # every wrench came after the start was accepted
    assert [e["event"] for e in events.items[accepted - 1:]] == ["start_demo"] + ["insert_here"] * 5 + ["finish_demo"]
    assert ros.spin_until(lambda: teacher.popen.poll() is not None, 20) and teacher.popen.returncode == 0
    assert "the recorder is not ready" in teacher.output()
    demo = Demonstration.load(tmp_path / "demo_001.json")
    assert demo.gripper == ("open", "open", "closed", "closed", "open")
    assert np.all(np.diff([k.stamp for k in demo.key_poses]) > 0)
