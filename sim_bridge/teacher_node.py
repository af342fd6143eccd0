"""The ``sim_teacher`` node: :class:`~sim_bridge.teacher.HandTeacher` over ROS 2.

For each scenario of the ``scenarios`` parameter it (optionally) sets the sim's ``scenario``
and ``seed`` parameters and calls the sim's ``reset``, then teaches one demonstration: it calls
the recorder's ``start_demo`` and, once the recorder has accepted it, takes the arm: it
publishes the hand's wrench on ``sim/hand_wrench`` (frame ``panda_link0``) from
``joint_states`` at ``update_rate`` (sim time), and calls the recorder's ``insert_here`` and
``finish_demo`` and the gripper service when the teacher says so. Calls are made one at a
time, in order; a service that is missing for ``service_timeout`` s or answers
``success = false`` ends the session with exit code 1 and the reason in the log; exit code 0
when every demonstration was taught, 2 on a bad parameter (an unknown scenario among them).

Tasks. A scenario may be of any task of the sim (:mod:`sim_bridge.tasks`: the drill's, ``peg*``,
``plate*``); the task's teaching script (:data:`~sim_bridge.tasks.TEACHING_SCRIPTS`) gives the plan
and the style, the same as the in-process teachers' (``tools/make_peg_examples.py``,
``tools/make_plate_examples.py``), so demonstration k with ``seed`` s aims at the key positions the
in-process teacher with seed ``s + k`` aims at (in the task's style; its speeds and waits may differ:
they draw the same random numbers). What a file holds is the recorder's choice:
``frames`` (the drill: ``drill``; peg-in-hole and plate pushing: ``['']``, none) and ``context``
(plate pushing: ``[plate.x, plate.y]``). A taught stop (``insert_here`` twice without moving, above
the hole and at the plate) is a stop in the file through the recorder's ``stop_distance``.

Starting. A recorder started at the same time may not have received a joint state yet; it then
refuses ``start_demo`` with that reason. The teacher calls ``start_demo`` again (every
:data:`START_RETRY_PERIOD` s) while it is refused for want of a joint state, for up to
``service_timeout`` s, and publishes no wrench meanwhile: the arm is not moved, and a
``lockstep`` sim, which runs only while hand wrenches or commands arrive, keeps its time still
(it republishes its state, so the recorder gets one). Only then does the hand take the arm, so
no part of the demonstration is shown before the recorder listens. The teacher's own
``start_demo`` event (after it has held the start pose for a moment) is therefore not called
again.

The sim may run in ``realtime`` or ``lockstep`` mode (the hand's wrenches make a lockstep
sim run in real time, see :mod:`sim_bridge.node`). A lockstep sim that no wrench reached for its
idle timeout (the teacher or the sim held up on a loaded machine) stands still and republishes its
state with the same stamp: the teacher then sends its last wrench again (the hand is still on the
arm), so the sim runs on and the next update comes. The plan comes from the scenario's
constants, so with ``reset_sim`` false the sim must already be in that scenario.

Names are relative to the node's namespace (in the root namespace ``/sim/hand_wrench``,
``/joint_states``, ``/kp_recorder/start_demo``, ``/gripper/command``, ``/sim_bridge/reset``).

Parameters (:data:`PARAMETER_SPECS`, each with its range in its descriptor): ``scenarios``
(string array), ``seed`` (int, seeds the teaching style; demo k uses ``seed + k``),
``scenario_seed`` (the sim's seed, set with each scenario, so that the ``random`` layout is the
same on both sides), ``update_rate`` (Hz), ``recorder`` (namespace of the recorder's services),
``gripper_service``, ``sim_node`` (name of the sim node), ``reset_sim`` (bool),
``service_timeout`` (s), and ``style.<field>`` for every field of
:class:`~sim_bridge.teacher.TeachingStyle`: their defaults are the drill's teacher's; a task with a
style of its own (the experts of peg-in-hole and plate pushing) is taught in that style, with every
``style.*`` parameter whose value is not the drill's default put in (``style.speed:=0.2`` makes
every task's teacher faster; at its default 0.12 the peg's expert keeps 0.10). ``scenarios`` and
the three names are read-only (the session and its clients are set up at start-up); the others may
be changed at run time: ``update_rate`` and ``service_timeout`` act at once, the seeds,
``reset_sim`` and the style from the next demonstration. Every change is checked (the style of
each task of the session as a whole, as :class:`~sim_bridge.teacher.TeachingStyle` checks it) and
refused with the reason.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import asdict, fields, replace

import numpy as np
import rclpy
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.exceptions import NameValidationException, ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.validate_topic_name import validate_topic_name
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from kp_promp.robot import BASE_FRAME, JOINT_NAMES, PandaModel
from kp_promp.ros.parameters import Spec, declare_parameters
from sim_bridge.tasks import make_task_scenario, teaching_script
from sim_bridge.teacher import HandTeacher, TeachingStyle

__all__ = ["PARAMETER_SPECS", "START_RETRY_PERIOD", "TeacherNode", "run", "task_style"]

_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
#: s (wall) between calls of start_demo while the recorder has no joint state yet.
START_RETRY_PERIOD = 0.1
#: A start_demo refused with this in its message is retried: the recorder has no fresh joint state.
_NOT_READY = "joint state"


def _scenarios_problem(names: list[str]) -> str | None:
    if not names:
        return "name at least one scenario"
    for name in names:
        try:
            teaching_script(name)
        except ValueError as error:
            return str(error)
    return None


def _service_problem(name: str) -> str | None:
    try:
        validate_topic_name(f"{name.rstrip('/')}/x", is_service=True)
    except NameValidationException as error:
        return str(error).splitlines()[0]
    return None


def _range_problem(value: list[float]) -> str | None:
    if len(value) != 2 or not 0 <= value[0] <= value[1] < float("inf"):
        return f"expected [low, high] with 0 <= low <= high, got {list(value)!r}"
    return None


#: What each style field is (TeachingStyle's docstring in short), with its unit.
_STYLE = {
    "speed": "m/s: mean peak hand speed of a stroke",
    "speed_variability": "standard deviation of the log of a stroke's speed factor",
    "angular_speed": "rad/s: peak turning speed of the hand",
    "hesitation_probability": "probability that a stroke stops half-way for a while",
    "hesitation_duration": "s: [low, high] of such a pause",
    "correction_probability": "probability that a stroke overshoots its goal and is corrected",
    "overshoot": "m: overshoot of such a stroke",
    "placement_noise": "m per axis: standard deviation of where a key position is placed",
    "orientation_noise": "rad per axis: standard deviation of a key orientation",
    "dwell": "s: [low, high] of the wait at a key position before insert here",
    "tremor_force": "N: amplitude of the physiological tremor (8-12 Hz)",
    "drift": "m: standard deviation of the slow wander of the hand around its goal",
    "stiffness": "N/m: the hand's stiffness",
    "damping": "N s/m: the hand's damping",
    "load_gain": "N/(m s): integral gain that takes up a load",
    "rotational_stiffness": "Nm/rad",
    "rotational_damping": "Nm s/rad",
    "max_force": "N: limit of the hand's push",
    "max_torque": "Nm: limit of the hand's twist",
    "settle_tolerance": "m (and m/s x 10) below which the person is satisfied with a key position",
    "insert_keys": "say insert here at key positions (false: a full trajectory between start and finish)",
}
_POSITIVE = ("speed", "angular_speed", "stiffness", "settle_tolerance")


def _style_spec(name: str, default: object) -> Spec:
    if isinstance(default, bool):
        return Spec(default, _STYLE[name])
    if isinstance(default, tuple):
        return Spec([float(v) for v in default], _STYLE[name], check=_range_problem,
                    constraints="[low, high], 0 <= low <= high")
    return Spec(float(default), _STYLE[name], low=0.0, low_open=name in _POSITIVE,
                high=1.0 if name.endswith("probability") else None)


def _style_value(value: object) -> object:
    """A parameter's value as TeachingStyle takes it: arrays (lists, array.array, numpy) as tuples."""
    return value if isinstance(value, (bool, int, float, str)) else tuple(float(v) for v in value)


def task_style(style: TeachingStyle, values: dict[str, object]) -> TeachingStyle:
    """A task's ``style`` with each of ``values`` (field -> value, from the ``style.*`` parameters) that is not
    the drill's default (:class:`~sim_bridge.teacher.TeachingStyle`'s) put in; ValueError if that is no style."""
    defaults = asdict(TeachingStyle())
    return replace(style, **{name: value for name, value in values.items() if value != defaults[name]})


#: The parameters (docs/design.md, sim_teacher; there is no YAML).
PARAMETER_SPECS: dict[str, Spec] = {
    "scenarios": Spec(["demo1"], "scenario presets to teach (of any task: drill, peg*, plate*), one demonstration "
                                 "each", read_only=True, check=_scenarios_problem),
    "seed": Spec(0, "seed of the teaching style; demonstration k uses seed + k", low=0),
    "scenario_seed": Spec(0, "the sim's seed (its random layout and camera noise), set with the scenario", low=0),
    "update_rate": Spec(200.0, "Hz (sim time) at which the hand's wrench is updated", low=0.0, low_open=True,
                        high=10_000.0),
    "recorder": Spec("kp_recorder", "namespace of the recorder's start_demo, insert_here, finish_demo",
                     read_only=True, check=_service_problem),
    "gripper_service": Spec("gripper/command", "std_srvs/SetBool of the gripper", read_only=True,
                            check=_service_problem),
    "sim_node": Spec("sim_bridge", "the sim node, whose scenario parameter and reset service are used",
                     read_only=True, check=_service_problem),
    "reset_sim": Spec(True, "set the sim's scenario and reset it before each demonstration"),
    "service_timeout": Spec(10.0, "s to wait for a service (and for the recorder to accept start_demo)",
                            low=0.0, low_open=True),
    **{f"style.{name}": _style_spec(name, default) for name, default in asdict(TeachingStyle()).items()},
}


class TeachingFailed(RuntimeError):
    """The session cannot go on (a missing or refusing service, a bad parameter)."""


class TeacherNode(Node):
    """Teaches the ``scenarios`` one after the other; :attr:`finished` and :attr:`failure` tell how it ended."""

    def __init__(self):
        super().__init__("sim_teacher")
        declare_parameters(self, PARAMETER_SPECS, on_set=self._check_style)
        self.scenarios = list(self.get_parameter("scenarios").value)
        problem = self._check_style({})
        if problem is not None:
            raise ValueError(problem)
        self.model = PandaModel()
        self._wrench_pub = self.create_publisher(WrenchStamped, "sim/hand_wrench", _QOS)
        self._state_topic = self.create_subscription(JointState, "joint_states", self._on_state, _QOS).topic_name
        recorder, sim = (self.get_parameter(name).value.rstrip("/") for name in ("recorder", "sim_node"))
        self._service_clients = {
            "start_demo": self.create_client(Trigger, f"{recorder}/start_demo"),
            "insert_here": self.create_client(Trigger, f"{recorder}/insert_here"),
            "finish_demo": self.create_client(Trigger, f"{recorder}/finish_demo"),
            "gripper": self.create_client(SetBool, self.get_parameter("gripper_service").value),
            "reset": self.create_client(Trigger, f"{sim}/reset"),
            "set_parameters": self.create_client(SetParameters, f"{sim}/set_parameters")}
        self._calls: deque[tuple[str, object]] = deque()
        self._pending: tuple[str, object, float] | None = None
        self._waiting_since: float | None = None
        self._not_before = 0.0  # (monotonic) the next call waits until then: a start_demo retry
        self._teacher: HandTeacher | None = None
        self._demo = -1
        self._last_stamp = -1.0
        self._wrench: tuple[np.ndarray, np.ndarray] | None = None  # the hand's last (force, torque)
        self._start_accepted = False  # the recorder accepted start_demo: the hand takes the arm
        self._start_refused_since: float | None = None
        self._next_update = 0.0
        self.finished = False
        self.failure: str | None = None
        self._created = time.monotonic()
        self.create_timer(0.01, self._service_calls)
        self._next_demo()

    def _style(self, style: TeachingStyle, changes: dict | None = None) -> TeachingStyle:
        """The style of a task taught in ``style`` as the parameters (``changes`` applied) give it
        (:func:`task_style`); ValueError if that is not a style."""
        values = {item.name: _style_value(self.get_parameter(f"style.{item.name}").value)
                  for item in fields(TeachingStyle)}
        values.update({name.removeprefix("style."): _style_value(value)
                       for name, value in (changes or {}).items() if name.startswith("style.")})
        return task_style(style, values)

    def _check_style(self, changes: dict) -> str | None:
        """Refuse a change that leaves no valid TeachingStyle for a task of the session (e.g. dwell low above
        high)."""
        try:
            for name in dict.fromkeys(self.scenarios):
                self._style(teaching_script(name).style, changes)
        except ValueError as error:
            return str(error)
        return None

    # ------------------------------------------------------------------ the session
    def _next_demo(self) -> None:
        self._demo += 1
        self._teacher = None
        self._start_accepted, self._start_refused_since = False, None
        if self._demo == len(self.scenarios):
            self.finished = True
            self.get_logger().info(f"taught {len(self.scenarios)} demonstration(s)")
            return
        name = self.scenarios[self._demo]
        self.get_logger().info(f"demonstration {self._demo + 1}/{len(self.scenarios)}: scenario {name!r}")
        if self.get_parameter("reset_sim").value:
            parameters = [Parameter(name="scenario", value=ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                                          string_value=name)),
                          Parameter(name="seed", value=ParameterValue(
                              type=ParameterType.PARAMETER_INTEGER,
                              integer_value=self.get_parameter("scenario_seed").value))]
            self._calls.append(("set_parameters", SetParameters.Request(parameters=parameters)))
            self._calls.append(("reset", Trigger.Request()))
        # the reset sim's state arrives before start_demo is answered: the hand starts from it
        self._calls.append(("start_demo", Trigger.Request()))

    def _start_teacher(self) -> None:
        name = self.scenarios[self._demo]
        script = teaching_script(name)
        scenario = make_task_scenario(name, self.get_parameter("scenario_seed").value)
        seed = self.get_parameter("seed").value + self._demo
        style = self._style(script.style)  # as the parameters are now
        self._teacher = HandTeacher(script.plan(scenario), style, seed=seed, model=self.model)
        self._next_update, self._wrench = 0.0, None

    def _on_state(self, message: JointState) -> None:
        stamp = message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec
        if list(message.name) != list(JOINT_NAMES):
            self.get_logger().warn("joint states with unexpected names ignored", throttle_duration_sec=1.0)
            return
        if self._teacher is None and self._start_accepted:
            self._start_teacher()
        republished, self._last_stamp = stamp == self._last_stamp, stamp
        if self._teacher is None or self._teacher.done:
            return
        if republished and self._wrench is not None:
            # a lockstep sim that stood still (no wrench reached it for its idle timeout, e.g. on a loaded
            # machine) republishes its state: the hand is still there, so its last wrench is sent again
            self._publish_wrench(message.header.stamp, *self._wrench)
            return
        if stamp < self._next_update:
            return
        self._next_update = stamp + 1.0 / self.get_parameter("update_rate").value
        command = self._teacher.update(stamp, message.position, message.velocity)
        self._wrench = (command.force, command.torque)
        self._publish_wrench(message.header.stamp, command.force, command.torque)
        for event in command.events:
            if event != "start_demo":  # called already, before the hand took the arm
                self._calls.append(self._event_call(event))

    def _event_call(self, event: str) -> tuple[str, object]:
        if event in ("grasp", "release"):
            return "gripper", SetBool.Request(data=event == "grasp")
        return event, Trigger.Request()

    def _publish_wrench(self, stamp, force: np.ndarray, torque: np.ndarray) -> None:
        message = WrenchStamped()
        message.header.stamp, message.header.frame_id = stamp, BASE_FRAME
        message.wrench.force.x, message.wrench.force.y, message.wrench.force.z = map(float, force)
        message.wrench.torque.x, message.wrench.torque.y, message.wrench.torque.z = map(float, torque)
        self._wrench_pub.publish(message)

    # ------------------------------------------------------------------ service calls, one at a time
    def _service_calls(self) -> None:
        if self.finished or self.failure:
            return
        try:
            if self._last_stamp < 0.0:  # nothing to do before the sim's first joint state
                self._check_sim_alive()
                return
            self._check_pending()
            self._issue_next()
        except TeachingFailed as error:
            self.failure = str(error)
            self.get_logger().error(self.failure)
            self._publish_wrench(self.get_clock().now().to_msg(), np.zeros(3), np.zeros(3))
        if self._teacher is not None and self._teacher.done and not self._calls and self._pending is None:
            self._next_demo()

    def _check_sim_alive(self) -> None:
        waited = time.monotonic() - self._created
        if waited > self.get_parameter("service_timeout").value:
            raise TeachingFailed(f"no {self._state_topic} from the sim after {waited:.1f} s")

    def _check_pending(self) -> None:
        if self._pending is None:
            return
        name, future, since = self._pending
        if not future.done():
            if time.monotonic() - since > self.get_parameter("service_timeout").value:
                raise TeachingFailed(f"{self._service_clients[name].srv_name} did not answer")
            return
        self._pending = None
        response = future.result()
        if name == "set_parameters":
            refused = [result.reason for result in response.results if not result.successful]
            if refused:
                raise TeachingFailed(f"the sim refused scenario {self.scenarios[self._demo]!r}: {refused}")
        elif name == "start_demo" and not response.success and _NOT_READY in response.message:
            self._retry_start(response.message)
            return
        elif not response.success:
            raise TeachingFailed(f"{self._service_clients[name].srv_name} failed: {response.message}")
        if name == "start_demo":
            self._start_accepted = True
        self.get_logger().debug(f"{self._service_clients[name].srv_name}: {getattr(response, 'message', 'ok')}")

    def _retry_start(self, message: str) -> None:
        """The recorder has no joint state yet: call start_demo again soon, for up to service_timeout."""
        now = time.monotonic()
        self._start_refused_since = self._start_refused_since or now
        timeout = self.get_parameter("service_timeout").value
        if now - self._start_refused_since > timeout:
            raise TeachingFailed(f"{self._service_clients['start_demo'].srv_name} still refused after {timeout} s: "
                                 f"{message}")
        self.get_logger().info(f"the recorder is not ready ({message}): calling start_demo again",
                               throttle_duration_sec=1.0)
        self._calls.appendleft(("start_demo", Trigger.Request()))
        self._not_before = now + START_RETRY_PERIOD

    def _issue_next(self) -> None:
        if self._pending is not None or not self._calls or time.monotonic() < self._not_before:
            return
        name, request = self._calls[0]
        client = self._service_clients[name]
        now = time.monotonic()
        if not client.service_is_ready():
            self._waiting_since = self._waiting_since or now
            if now - self._waiting_since > self.get_parameter("service_timeout").value:
                raise TeachingFailed(f"service {client.srv_name} not available after "
                                     f"{now - self._waiting_since:.1f} s")
            return
        self._calls.popleft()
        self._waiting_since = None
        self._pending = (name, client.call_async(request), now)


def run(argv: list[str]) -> int:
    """Run the node until the session ends: 0 when every demonstration was taught, 1 on failure."""
    rclpy.init(args=argv)
    node = None
    try:
        node = TeacherNode()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not (node.finished or node.failure):
            executor.spin_once(timeout_sec=0.1)
        return 0 if node.finished else 1
    except (ValueError, ParameterException) as error:
        rclpy.logging.get_logger("sim_teacher").fatal(f"configuration error: {error}")
        return 2
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    except RuntimeError:  # rclpy's RCLError when a signal shuts the context down during a callback
        if rclpy.ok():
            raise
        return 0
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
