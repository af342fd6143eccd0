"""kp_controller as a process over real DDS: safe stop, names, parameters, implausible stamps.

The test process plays the robot (joint states and a drill pose at 200 Hz, the arm held still) and
reads the node's commands and events. Waiting is on events, log lines and counts, never on a fixed
sleep; a fixed spin only checks that nothing more comes.

Every stop is checked command by command (:func:`assert_safe_stop`): the ``idle`` event says how
many commands the stop sent and how many the node published in all, so the test knows which of the
received commands are the stop's. Each of them is either one rate-limit step towards zero from the
previous command (``TORQUE_RATE_LIMIT * control_period`` per joint, the guard's own arithmetic) or
the previous command again, until all are zero; then zeros until the end, for ``stop_hold_time``.
"""

import json
import math
import os
import signal

import numpy as np
import pytest
import rclpy
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.context import Context
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, String
from std_srvs.srv import SetBool, Trigger
from ros_testing import (PIN_CPU, cpu_latency_permitted, fifo_priorities, holds_cpu_latency_request, node_lines,
                         realtime_permitted, thread_cpus)
from synthetic import demo_set

from kp_promp.model import KPModel, learn
from kp_promp.robot import JOINT_NAMES, READY_CONFIGURATION, TORQUE_LIMITS, TORQUE_RATE_LIMIT
from kp_promp.ros.common import LATCHED, RELIABLE
from kp_promp.ros.controller import GAIN_PARAMETERS, PARAMETER_SPECS, RUN_TIME_PARAMETERS, ControllerNode
from kp_promp.ros.description import DESCRIPTION_SPECS

DRILL = ([0.5, -0.3, 0.0], [0.0, 0.0, 0.19866933, 0.98006658])
PERIOD = PARAMETER_SPECS["control_period"].default
HOLD = PARAMETER_SPECS["stop_hold_time"].default
#: One rate-limit step, computed as the node's guard computes it (TorqueGuard.apply).
STEP = TORQUE_RATE_LIMIT * PERIOD
#: A step towards zero is one subtraction: the test repeats it exactly, but allows one rounding at
#: the torque limits' magnitude (the commands travel as float64, unchanged, through CDR).
ROUNDING = float(np.spacing(TORQUE_LIMITS.max()))
ROBOT_PERIOD = 0.005  # s between the test robot's joint states
#: joint_state_timeout of the runs that must not end by themselves: on a loaded machine a reliable stream
#: can be held back for some 0.1 s (a lost sample is repaired before later ones are delivered)
PATIENT = 2.0
DEEP = QoSProfile(depth=10_000, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture(scope="module")
def long_model():
    """A pick and place of T = 15.8 s: runs that are stopped before they end."""
    return learn(demo_set(3, 6), 0.15, 2.0).to_json()


@pytest.fixture(scope="module")
def short_model():
    """The same skill at 20 times the velocity limit: T = 0.85 s."""
    return learn(demo_set(3, 6), 3.0, 50.0).to_json()


class Robot:
    """Joint states and a drill pose from the test node, as a robot and a camera would; the arm stays put."""

    def __init__(self, ros, joint_topic="/joint_states", pose_topic="/drill/pose"):
        self.ros = ros
        self.joint_pub = ros.node.create_publisher(JointState, joint_topic, RELIABLE)
        self.pose_pub = ros.node.create_publisher(PoseStamped, pose_topic, RELIABLE)
        self.joints_on, self.camera_on, self.nan, self.velocity, self.stamp_offset = True, True, False, 0.0, 0.0
        self.leap_every = 0  # every n-th joint state (if n > 0) is stamped at the end of 32-bit time
        self.drill = DRILL  # the pose the camera sees
        self.states = 0
        self.timer = ros.node.create_timer(ROBOT_PERIOD, self.publish)

    def publish(self):
        stamp = (self.ros.node.get_clock().now() + Duration(seconds=self.stamp_offset)).to_msg()
        if self.joints_on:
            message = JointState(name=list(JOINT_NAMES))
            message.header.stamp = stamp
            if self.leap_every and self.states % self.leap_every == 0:
                message.header.stamp.sec = 2**31 - 1
            q = np.full(7, np.nan) if self.nan else READY_CONFIGURATION
            message.position = [*map(float, q), 0.04, 0.04]
            message.velocity = [self.velocity] * 7 + [0.0, 0.0]
            self.joint_pub.publish(message)
            self.states += 1
        if not self.camera_on:
            return
        pose = PoseStamped()
        pose.header.frame_id, pose.header.stamp = "panda_link0", stamp
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = self.drill[0]
        o = pose.pose.orientation
        o.x, o.y, o.z, o.w = self.drill[1]
        self.pose_pub.publish(pose)


class Controller:
    """A kp_controller process with a robot, a latched model publisher, and what the node sends."""

    def __init__(self, ros, launch, *args, namespace="", joint_topic=None, state_timeout=PATIENT):
        self.ros, self.prefix = ros, namespace
        ros_args = ["-r", f"__ns:={namespace}"] if namespace else []
        if state_timeout is not None:
            ros_args += ["-p", f"joint_state_timeout:={state_timeout}"]
        self.process = launch("kp_controller", "--ros-args", *ros_args, *args)
        self.commands, self.events, self.references = [], [], []
        node = ros.node
        # deep queues: the middleware's thread takes every command (reference, phase) even while this process lags
        # behind a 1 kHz stream in Python (with the node's keep-last 10 alone some would be overwritten)
        node.create_subscription(Float64MultiArray, f"{namespace}/effort_controller/commands",
                                 lambda m: self.commands.append(np.array(m.data)), DEEP)
        events = node.create_subscription(String, f"{namespace}/kp_controller/events",
                                          lambda m: self.events.append(json.loads(m.data)), RELIABLE)
        node.create_subscription(PoseStamped, f"{namespace}/kp_controller/reference", self.references.append, DEEP)
        self.phases = []
        node.create_subscription(Float64, f"{namespace}/kp_controller/phase", lambda m: self.phases.append(m.data),
                                 DEEP)
        self.model_pub = node.create_publisher(String, f"{namespace}/kp_learner/model", LATCHED)
        self.robot = Robot(ros, joint_topic or f"{namespace}/joint_states", f"{namespace}/drill/pose")
        # a hang guard, not a budget: with background_fusion the node compiles its numba kernels before it
        # subscribes (a fresh clone has no cache: tens of CPU-seconds, minutes on a loaded machine)
        assert ros.spin_until(lambda: self.robot.joint_pub.get_subscription_count() > 0
                              and self.robot.pose_pub.get_subscription_count() > 0
                              and events.get_publisher_count() > 0, 300), self.process.output()

    def output(self) -> str:
        return self.process.output()

    def load(self, model_json: str) -> None:
        self.model_pub.publish(String(data=model_json))
        assert self.ros.spin_until(lambda: "model received" in self.output(), 20), self.output()

    def call(self, service: str) -> Trigger.Response:
        return self.ros.call(Trigger, f"{self.prefix}/kp_controller/{service}")

    def of_kind(self, kind: str) -> list[dict]:
        return [e for e in self.events if e["event"] == kind]

    def wait_for(self, kind: str, count: int = 1, timeout: float = 20.0) -> dict:
        assert self.ros.spin_until(lambda: len(self.of_kind(kind)) >= count, timeout), (kind, self.events,
                                                                                        self.output())
        return self.of_kind(kind)[count - 1]

    def start(self, retry_on: tuple[str, ...] = ()) -> None:
        """Start a run; retried while the node finds its latest joint state or pose too old (a loaded machine)."""
        for _ in range(20):
            response = self.call("start")
            if response.success or not any(word in response.message for word in ("stamped", "old", *retry_on)):
                break
            self.ros.spin_for(0.1)  # (pacing of the retries)
        assert response.success, response.message

    def start_and_load_up(self, torque: float = 5.0) -> None:
        """Start a run and let the torques grow (the arm does not follow) to ``torque`` Nm on some joint."""
        self.start()
        assert self.ros.spin_until(lambda: self.commands and np.max(np.abs(self.commands[-1])) >= torque, 20), \
            np.max(np.abs(self.commands[-1])) if self.commands else "no command"

    def set_parameters(self, values: dict):
        request = SetParameters.Request(parameters=[Parameter(n, value=v).to_parameter_msg() for n, v in values])
        return self.ros.call(SetParameters, f"{self.prefix}/kp_controller/set_parameters", request).results

    def get_parameters(self, names: list[str]) -> dict:
        response = self.ros.call(GetParameters, f"{self.prefix}/kp_controller/get_parameters",
                                 GetParameters.Request(names=names))
        return {n: parameter_value_to_python(v) for n, v in zip(names, response.values)}


def assert_rate_limited(commands: list[np.ndarray], period: float = PERIOD) -> None:
    """Every command within the torque limits and one rate step from the previous (the first from zero)."""
    torques = np.array(commands)
    assert np.all(np.isfinite(torques)) and np.all(np.abs(torques) <= TORQUE_LIMITS)
    steps = np.abs(np.diff(np.vstack([np.zeros(7), torques]), axis=0))
    assert steps.max() <= TORQUE_RATE_LIMIT * period + ROUNDING, steps.max()


def assert_safe_stop(controller: Controller, idle: dict, hold: float = HOLD, period: float = PERIOD) -> np.ndarray:
    """The stop's commands: a ramp to zero at the rate limit, then zeros held for ``hold``; returns them."""
    ros = controller.ros
    assert ros.spin_until(lambda: len(controller.commands) >= idle["published"], 10)
    assert len(controller.commands) == idle["published"], "commands after idle, or lost ones"
    commands = np.array(controller.commands)
    assert_rate_limited(controller.commands, period)
    n = idle["commands"]
    stop, previous = commands[len(commands) - n:], commands[len(commands) - n - 1]
    step = TORQUE_RATE_LIMIT * period
    for k, command in enumerate(stop):
        towards_zero = np.minimum(np.maximum(0.0, previous - step), previous + step)
        assert np.all(np.abs(command - towards_zero) <= ROUNDING) or np.array_equal(command, previous), \
            (k, previous, command)
        previous = command
    zeros = np.flatnonzero(~stop.any(axis=1))
    assert len(zeros) == idle["zeros"] >= 1, (len(zeros), idle)
    assert zeros[0] + len(zeros) == n, "a non-zero command after the first zero"
    # no faster than the limit: from the largest torque t the first zero is command ceil(t / step) at the earliest
    assert zeros[0] + 1 >= math.ceil(np.max(np.abs(commands[len(commands) - n - 1])) / step - 1e-9), "too steep"
    assert idle["held"] >= hold
    return stop


def assert_silent_after(controller: Controller, seconds: float = 0.3) -> None:
    count = len(controller.commands)
    controller.ros.spin_for(seconds)  # (nothing to wait for: the absence of commands)
    assert len(controller.commands) == count


# -- the safe stop ---------------------------------------------------------------------------------


def test_stop_on_request_ramps_to_zero_then_holds_it(ros, launch, long_model):
    controller = Controller(ros, launch)
    controller.load(long_model)
    assert not controller.call("stop").success  # nothing to stop yet
    controller.start_and_load_up()
    controller.robot.camera_on = False  # the camera loses the drill: reported once, the last pose is kept
    stale = controller.wait_for("stale_pose")
    assert stale["frame"] == "drill" and stale["age"] > PARAMETER_SPECS["object_pose_timeout"].default
    count = len(controller.commands)
    assert ros.spin_until(lambda: len(controller.commands) > count + 20)  # still commanding
    response = controller.call("stop")
    assert response.success and "ramp" in response.message, response.message
    stopped = controller.wait_for("stopped")
    assert stopped["reason"] == "request" and stopped["message"] == "stopped on request"
    idle = controller.wait_for("idle")
    assert idle["reason"] == "request"
    stop = assert_safe_stop(controller, idle)
    assert len(stop) - idle["zeros"] >= 5  # the ramp took several steps (5 Nm at 1 Nm per command)
    assert_silent_after(controller)
    assert not controller.call("stop").success
    assert len(controller.of_kind("stale_pose")) == 1
    assert controller.process.alive()


def test_done_ramps_to_zero_then_holds_it(ros, launch, short_model):
    controller = Controller(ros, launch, "-p", "gripper_dwell:=0.0")
    controller.load(short_model)
    controller.start()
    done = controller.wait_for("done")
    assert done["reason"] == "finished" and "skill finished" in done["message"]
    # ~/phase after each reference: from the start to the end of the skill, never back
    assert ros.spin_until(lambda: len(controller.phases) >= len(controller.references) > 5, 10)
    # the first comes 10 cycles after the start: as far as any 10 cycles go (the robot's timer is slower than
    # 1 kHz on a loaded machine, and each cycle advances the phase by its states' stamp difference)
    steps = np.diff(controller.phases)
    assert np.all(steps >= 0) and controller.phases[0] <= 2.0 * steps.max()
    # every 10th cycle (reference_divider): the last one within 10 cycles of the end, T = 0.85 s; 10 cycles are
    # 10 ms of phase at 1 kHz, more where the robot's stamps come slower (a loaded machine): as far as the most
    # that 10 cycles went in this run, with half of that again for the last ones
    total = KPModel.from_json(short_model).timing.total
    assert 0.0 <= total - controller.phases[-1] <= max(0.011, 1.5 * steps.max())
    idle = controller.wait_for("idle")
    assert idle["reason"] == "finished"
    stop = assert_safe_stop(controller, idle)
    assert len(stop) > idle["zeros"]  # the arm held still: torques were up when the skill ended
    assert_silent_after(controller)
    assert "gripper service /gripper/command is not available" in controller.output()


@pytest.mark.parametrize("how, period", [("silent", PERIOD), ("nan", 0.004)])
def test_stale_joint_states_stop_ramps_on_the_timer(ros, launch, long_model, how, period):
    """No (usable) joint state: the stop's commands come from the timer, a control period apart at least."""
    controller = Controller(ros, launch, "-p", f"control_period:={period}", state_timeout=None)
    controller.load(long_model)
    controller.start_and_load_up()
    if how == "silent":
        controller.robot.joints_on = False
    else:
        controller.robot.nan = True  # NaN joint states: ignored, so the state gets stale
    stopped = controller.wait_for("stopped")
    assert stopped["reason"] == "stale_joint_states" and "no plausible new joint state" in stopped["message"]
    idle = controller.wait_for("idle")
    stop = assert_safe_stop(controller, idle, period=period)
    assert len(stop) > idle["zeros"]
    # the timer keeps them at least a control period apart: n zeros span (n - 1) periods at least
    assert idle["zeros"] <= idle["held"] / period + 1 + 1e-9
    assert_silent_after(controller)
    if how == "nan":
        assert "ignored a joint state" in controller.output()
    assert controller.process.alive()


@pytest.mark.parametrize("signals", [[signal.SIGINT], [signal.SIGTERM], [signal.SIGINT, signal.SIGINT]])
def test_a_signal_stops_safely_then_exits(ros, launch, long_model, signals):
    """The ramp always; the hold too, unless a second signal cuts it short."""
    controller = Controller(ros, launch)
    controller.load(long_model)
    controller.start_and_load_up()
    controller.process.popen.send_signal(signals[0])
    if len(signals) > 1:  # once the first is handled (a second one before that would merge with it)
        controller.wait_for("stopped")
        controller.process.popen.send_signal(signals[1])
    assert ros.spin_until(lambda: not controller.process.alive(), 20), controller.output()
    assert controller.process.popen.returncode == 0, controller.output()
    idle = controller.wait_for("idle", timeout=5)
    assert controller.wait_for("stopped")["reason"] == idle["reason"] == "shutdown"
    assert len(assert_safe_stop(controller, idle, hold=HOLD if len(signals) == 1 else 0.0)) > idle["zeros"]
    if len(signals) > 1:
        assert idle["held"] < HOLD
    assert "Traceback" not in controller.output()


def test_the_1khz_thread_runs_at_the_realtime_priority_cpu_latency_and_cpus_asked_for(ros, launch):
    """realtime_priority:=7: the thread of the joint states and the cycle (one, no other) is SCHED_FIFO 7;
    cpu_dma_latency:=0: the node holds a PM QoS request; or for each, the node warns that the system does not
    permit it and runs on; cpu_affinity: every thread of the process on that CPU."""
    controller = Controller(ros, launch, "-p", "realtime_priority:=7", "-p", "cpu_dma_latency:=0",
                            "-p", f"cpu_affinity:=[{PIN_CPU}]")
    assert thread_cpus(controller.process.pid) == {(PIN_CPU,)}, controller.output()
    if realtime_permitted():
        assert ros.spin_until(lambda: fifo_priorities(controller.process.pid) == [7], 15.0), controller.output()
    else:
        assert ros.spin_until(lambda: "the thread runs under the normal policy" in controller.output(), 15.0)
        assert fifo_priorities(controller.process.pid) == []
    if cpu_latency_permitted():
        assert holds_cpu_latency_request(controller.process.pid), controller.output()
        assert ros.spin_until(lambda: "CPU wake-up latency held at 0 us" in controller.output(), 15.0)
    else:
        assert ros.spin_until(lambda: "the CPUs may halt between cycles" in controller.output(), 15.0)
        assert not holds_cpu_latency_request(controller.process.pid)
    assert controller.process.stop(signal.SIGINT) == 0, controller.output()


def test_a_signal_while_idle_exits_at_once(ros, launch):
    controller = Controller(ros, launch)
    assert controller.process.stop(signal.SIGINT) == 0, controller.output()
    assert not controller.commands and "Traceback" not in controller.output()


def test_refused_states_end_the_run_after_the_timeout(ros, launch, long_model):
    """Joint velocities no Panda reaches: no start on them; mid-run no command, one refused event, a safe stop."""
    controller = Controller(ros, launch, state_timeout=None)
    controller.robot.velocity = 1e200  # from before the model: the latest state is such a one
    controller.load(long_model)
    assert "not one of a Panda: joint velocities beyond 2 times" in controller.call("start").message
    controller.robot.velocity = 0.0
    controller.start(retry_on=("not one of a Panda",))  # once a plausible state is in
    assert ros.spin_until(lambda: controller.commands and np.max(np.abs(controller.commands[-1])) >= 5.0, 20)
    controller.robot.velocity = 1e200
    stopped = controller.wait_for("stopped")
    assert stopped["reason"] == "refused" and "no command could be sent" in stopped["message"]
    refused = controller.of_kind("refused")
    assert len(refused) == 1 and "beyond 2 times the Panda's limits" in refused[0]["reason"], refused
    # the stop needs no plausible state: the states that still come pace its ramp
    assert len(assert_safe_stop(controller, controller.wait_for("idle"))) > 5
    assert_silent_after(controller)
    assert controller.process.alive()


def test_a_start_during_the_hold_takes_over_from_the_torque_on_the_wire(ros, launch, long_model):
    controller = Controller(ros, launch, "-p", "stop_hold_time:=2.0")
    controller.load(long_model)
    controller.start_and_load_up()
    assert not controller.call("start").success  # already running
    assert controller.call("stop").success
    assert ros.spin_until(lambda: controller.commands and not controller.commands[-1].any(), 10)
    count = len(controller.commands)
    controller.start()  # during the hold
    assert controller.wait_for("started", 2)
    assert ros.spin_until(lambda: len(controller.commands) > count + 20)
    assert not controller.of_kind("idle")  # the hold was handed over, not finished
    assert_rate_limited(controller.commands)
    assert "hands over to the new run" in controller.output()


# -- implausible stamps ----------------------------------------------------------------------------


def test_one_implausible_stamp_is_dropped_and_a_run_of_them_stops(ros, launch, long_model):
    controller = Controller(ros, launch)
    controller.load(long_model)
    controller.start_and_load_up()
    # single states stamped in 2038 amid good ones; one in ten, for the node may miss one while busy
    controller.robot.leap_every = 10
    assert ros.spin_until(lambda: "dropped a joint state: its stamp jumped by" in controller.output(), 10)
    count = len(controller.commands)
    assert ros.spin_until(lambda: len(controller.commands) > count + 2 * PATIENT / ROBOT_PERIOD, 30)
    assert not controller.of_kind("stopped")  # the run went on, longer than joint_state_timeout
    controller.robot.leap_every, controller.robot.stamp_offset = 0, 1000.0  # every stamp leaps: none is plausible
    stopped = controller.wait_for("stopped")
    assert stopped["reason"] == "implausible_stamps" and "dropped for implausible stamps" in stopped["message"]
    assert len(assert_safe_stop(controller, controller.wait_for("idle"))) > 0
    # idle, a leap that the next state confirms is the robot's new clock: a run starts on it
    controller.start()
    assert controller.wait_for("started", 2)
    assert controller.process.alive()


# -- names -----------------------------------------------------------------------------------------


def test_names_follow_the_namespace_and_remappings(ros, launch, long_model):
    requests = []

    def gripper(request, response):
        requests.append(request.data)
        response.success = True
        return response

    ros.node.create_service(SetBool, "/arm/gripper/command", gripper)
    controller = Controller(ros, launch, "-r", "joint_states:=robot/joint_states", "-p", "stop_hold_time:=0",
                            "-p", "payload_mass:=1", "-p", "damping:=30", namespace="/arm",
                            joint_topic="/arm/robot/joint_states")
    assert ros.spin_until(lambda: ros.node.count_clients("/arm/gripper/command") == 1, 20)
    controller.load(long_model)
    controller.start_and_load_up(torque=2.0)
    started = controller.wait_for("started")
    assert started["gains"]["payload_mass"] == 1.0 and started["gains"]["damping"] == 30.0  # integers taken
    assert ros.spin_until(lambda: requests == [False], 10)  # the gripper opens at the start
    assert ros.spin_until(lambda: controller.references, 10)
    assert controller.call("stop").success
    idle = controller.wait_for("idle")
    assert idle["zeros"] == 1 and idle["held"] == 0.0  # stop_hold_time 0: one zero command
    assert_safe_stop(controller, idle, hold=0.0)
    assert ros.node.count_publishers("/effort_controller/commands") == 0
    assert ros.node.count_publishers("/arm/effort_controller/commands") == 1
    assert ros.node.count_subscribers("/arm/robot/joint_states") == 1
    assert ros.node.count_subscribers("/arm/kp_learner/model") == 1


def test_a_moved_drill_is_fused_and_retimed_on_the_worker_thread(ros, launch, long_model):
    """retiming and background_fusion on: a push of the drill re-times the rest of the run, and the
    commands stay within the limits and rate-limited throughout; the stop is as safe as ever."""
    controller = Controller(ros, launch, "-p", "retiming:=true", "-p", "background_fusion:=true")
    controller.load(long_model)
    controller.start()
    started = controller.wait_for("started")
    assert started["retiming"] is True and started["background_fusion"] is True
    assert ros.spin_until(lambda: len(controller.commands) > 200, 20)
    controller.robot.drill = ([DRILL[0][0] + 0.06, DRILL[0][1] + 0.04, 0.0], DRILL[1])  # pushed 7 cm
    # the cycle that first runs on the new timing says so (the guard only against a hang: the run lasts 15.8 s
    # of joint-state stamps, and every new pose asks again when a worker was too late for its switch)
    retimed = controller.wait_for("retimed", timeout=120.0)
    assert retimed["retimings"] == 1 and retimed["phase"] > 0.0, retimed
    assert abs(retimed["duration"] - started["duration"]) > 1e-3, (retimed, started)  # the rest's new timing
    assert controller.call("stop").success
    stopped = controller.wait_for("stopped")
    assert stopped["retimings"] >= 1, stopped
    assert_safe_stop(controller, controller.wait_for("idle"))
    assert "Traceback" not in controller.output()


def test_retiming_is_off_by_default_and_counts_none(ros, launch, long_model):
    controller = Controller(ros, launch)
    controller.load(long_model)
    controller.start()
    started = controller.wait_for("started")
    assert started["retiming"] is False and started["background_fusion"] is False
    controller.robot.drill = ([DRILL[0][0] + 0.06, DRILL[0][1] + 0.04, 0.0], DRILL[1])
    assert ros.spin_until(lambda: len(controller.commands) > 600, 30)
    assert controller.call("stop").success
    assert controller.wait_for("stopped")["retimings"] == 0
    assert not controller.of_kind("retimed")


# -- parameters ------------------------------------------------------------------------------------


def _below(spec):
    return spec.low if spec.low_open else spec.low - (1 if isinstance(spec.default, int) else 0.5 * abs(spec.low) + 1)


def _start_up_cases():
    """(name, value as on the command line, a phrase of the reason): out of range and of the wrong type."""
    cases = []
    for name, spec in PARAMETER_SPECS.items():
        if name in DESCRIPTION_SPECS:
            continue  # below
        if isinstance(spec.default, bool):
            cases += [(name, "maybe", "expected bool"), (name, "1", "expected bool")]
        elif isinstance(spec.default, (int, float)):
            cases.append((name, repr(spec.high * 2), "must be <="))
            cases.append((name, repr(_below(spec)), "must be >"))
            cases.append((name, "fast", "expected"))
        elif name == "cpu_affinity":
            cases += [(name, "[-1]", "do not exist"), (name, f"[{os.cpu_count()}]", "do not exist"),
                      (name, "[a, b]", "expected integer[]"), (name, "0", "expected integer[]")]
        else:
            cases.append((name, "[1drill]" if name == "frames" else "bad topic", "not a valid"))
            cases.append((name, "5", "expected"))
    cases += [("damping", ".nan", "must be a finite number"), ("damping", "nan", "damping"),
              ("reference_divider", "1.5", "expected integer"), ("frames", "[drill, drill]", "named twice"),
              ("joint_state_timeout", "0.0005", "larger than control_period"),
              ("joint_prefix", "ur5", "must be one of panda, fr3"), ("joint_prefix", "5", "expected"),
              ("robot_description", "'<robot name=\"x\">'", "not a usable URDF"),
              ("ee_frame", "tool0", "no frame 'tool0'")]
    return cases


def refusal(name: str, value: str) -> str:
    """Why the node refuses to start with ``-p name:=value`` on its command line, in a context of its own."""
    context = Context()
    rclpy.init(args=["kp_controller", "--ros-args", "-p", f"{name}:={value}"], context=context)
    try:
        with pytest.raises((ValueError, ParameterException)) as refused:
            ControllerNode(context=context)
        return str(refused.value)
    finally:
        rclpy.shutdown(context=context)


def test_every_bad_start_up_value_is_refused_naming_the_parameter():
    """The node's own construction, parsing the command line as the process does (run_node: exit code 2)."""
    cases = _start_up_cases()
    assert {name for name, _, _ in cases} == set(PARAMETER_SPECS)
    for name, value, phrase in cases:
        reason = refusal(name, value)
        assert f"parameter {name}" in reason and phrase in reason, (name, value, reason)


@pytest.mark.parametrize("name, value, phrase", [("damping", "-2.0", "must be >="), ("frames", "5", "expected"),
                                                 ("ee_frame", "tool0", "no frame 'tool0'")])
def test_a_bad_start_up_value_exits_with_code_2_and_one_line(ros, launch, name, value, phrase):
    process = launch("kp_controller", "--ros-args", "-p", f"{name}:={value}")
    assert ros.spin_until(lambda: not process.alive(), 60)
    output = process.output()
    assert process.stop() == 2, output
    assert f"parameter {name}" in output and phrase in output and "configuration error" in output, output
    assert "Traceback" not in output and len(node_lines(output)) == 1, output


def test_run_time_changes_are_checked_and_gains_apply_from_the_next_start(ros, launch, long_model):
    controller = Controller(ros, launch)
    controller.load(long_model)
    controller.start_and_load_up(torque=2.0)
    first = controller.wait_for("started")["gains"]
    assert first["stiffness"] == 400.0 and first["damping"] == 40.0 and first["payload_mass"] == 0.0
    refused = []
    for name, spec in PARAMETER_SPECS.items():
        if name not in RUN_TIME_PARAMETERS:
            refused.append((name, spec.default, "read-only"))  # even its own value
            continue
        if isinstance(spec.default, bool):
            refused += [(name, "fast", "type"), (name, 1, "type")]
            continue
        refused += [(name, "fast", "type"), (name, spec.high * 2, ""), (name, _below(spec), "")]
        if isinstance(spec.default, float):
            refused.append((name, math.nan, ""))
    refused.append(("reference_divider", 0, ""))
    results = controller.set_parameters([(n, v) for n, v, _ in refused])
    for (name, value, phrase), result in zip(refused, results, strict=True):
        assert not result.successful and phrase in result.reason and result.reason, (name, value, result.reason)
    unchanged = {**{name: spec.default for name, spec in PARAMETER_SPECS.items()}, "joint_state_timeout": PATIENT}
    assert controller.get_parameters(list(PARAMETER_SPECS)) == unchanged
    # gains while running: accepted (integers for doubles), used from the next start
    accepted = controller.set_parameters([("stiffness", 100), ("damping", 15.5), ("payload_mass", 1),
                                          ("friction_compensation", 0.5), ("phase_slowing_distance", 1),
                                          ("retiming_threshold", 0.03), ("retiming_margin", 0.03),
                                          ("retiming_max_stretch", 2)])
    assert all(r.successful for r in accepted), accepted
    assert controller.get_parameters(["stiffness", "payload_mass"]) == {"stiffness": 100.0, "payload_mass": 1.0}
    assert controller.call("stop").success
    controller.wait_for("idle")
    controller.start()
    options = controller.wait_for("started", 2)["retiming_options"]
    assert options == {"threshold": 0.03, "margin": 0.03, "max_stretch": 2.0}
    second = controller.wait_for("started", 2)["gains"]
    assert second == {**first, "stiffness": 100.0, "damping": 15.5, "payload_mass": 1.0,
                      "friction_compensation": 0.5, "phase_slowing_distance": 1.0}
    # reference_divider at once: a reference per command instead of every tenth
    assert controller.set_parameters([("reference_divider", 1)])[0].successful
    commands, references = len(controller.commands), len(controller.references)
    assert ros.spin_until(lambda: len(controller.references) >= references + 50, 10)
    assert len(controller.commands) - commands < 100  # with 10 it would take 500 commands
    assert set(GAIN_PARAMETERS) < set(RUN_TIME_PARAMETERS)
    assert controller.call("stop").success
    assert_safe_stop(controller, controller.wait_for("idle", 2))
    assert controller.process.alive() and "Traceback" not in controller.output()


def test_models_that_do_not_load_are_refused_and_the_node_lives_on(ros, launch):
    controller = Controller(ros, launch)
    assert "no model" in controller.call("start").message
    controller.model_pub.publish(String(data="{not json"))
    assert ros.spin_until(lambda: "ignored a model" in controller.output(), 10)
    document = json.loads(learn(demo_set(3, 6), 0.15, 2.0).to_json())
    document["components"][0]["frames"]["base"]["mean"][0] = 10**400
    controller.model_pub.publish(String(data=json.dumps(document)))
    assert ros.spin_until(lambda: "mean[0]: not a finite number" in controller.output(), 10)
    controller.model_pub.publish(String(data="[" * 100_000 + "]" * 100_000))
    assert ros.spin_until(lambda: "nested deeper than 32 levels of arrays and objects" in controller.output(), 10)
    assert ros.spin_until(lambda: len(controller.of_kind("refused")) == 3, 10)
    assert controller.process.alive() and not controller.commands


def test_models_whose_context_the_node_cannot_read_are_refused(ros, launch):
    """A context of objects this node does not subscribe to, or without names: refused, the node lives on."""
    from synthetic import plate_demo_set
    controller = Controller(ros, launch)  # frames: [drill]
    plate = learn(plate_demo_set(3), 0.15, 2.0)
    controller.model_pub.publish(String(data=plate.to_json()))
    assert ros.spin_until(lambda: len(controller.of_kind("refused")) == 1, 10), controller.output()
    assert "reads objects ['plate'] this node does not subscribe to" in controller.of_kind("refused")[0]["reason"]
    unnamed = json.loads(plate.to_json())
    unnamed["context_names"] = []
    controller.model_pub.publish(String(data=json.dumps(unnamed)))
    assert ros.spin_until(lambda: len(controller.of_kind("refused")) == 2, 10), controller.output()
    assert "has no component names" in controller.of_kind("refused")[1]["reason"]
    assert "no model" in controller.call("start").message
    assert controller.process.alive() and not controller.commands
