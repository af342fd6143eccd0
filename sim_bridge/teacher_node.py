"""The ``sim_teacher`` node: :class:`~sim_bridge.teacher.HandTeacher` over ROS 2.

For each scenario of the ``scenarios`` parameter it (optionally) sets the sim's ``scenario``
and ``seed`` parameters and calls ``/sim_bridge/reset``, then teaches one demonstration: it
publishes the hand's wrench on ``/sim/hand_wrench`` (frame ``panda_link0``) from
``/joint_states`` at ``update_rate`` (sim time), and calls the recorder's ``start_demo``,
``insert_here`` and ``finish_demo`` and ``/gripper/command`` when the teacher says so. Calls
are made one at a time, in order; a service that is missing for ``service_timeout`` s or
answers ``success = false`` ends the session with exit code 1 and the reason in the log;
exit code 0 when every demonstration was taught, 2 on a bad parameter.

The sim may run in ``realtime`` or ``lockstep`` mode (the hand's wrenches make a lockstep
sim run in real time, see :mod:`sim_bridge.node`). The plan comes from the scenario's
constants, so with ``reset_sim`` false the sim must already be in that scenario.

Parameters: ``scenarios`` (string array), ``seed`` (int, seeds the teaching style; demo k
uses ``seed + k``), ``scenario_seed`` (the sim's seed, set with each scenario, so that the
``random`` layout is the same on both sides), ``update_rate`` (Hz), ``recorder``
(namespace of the recorder's services), ``gripper_service``, ``sim_node`` (name of the sim
node), ``reset_sim`` (bool), ``service_timeout`` (s), and ``style.<field>`` for every field
of :class:`~sim_bridge.teacher.TeachingStyle`.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import asdict, fields

import numpy as np
import rclpy
from geometry_msgs.msg import WrenchStamped
from rcl_interfaces.msg import Parameter, ParameterDescriptor, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_srvs.srv import SetBool, Trigger

from kp_promp.robot import BASE_FRAME, JOINT_NAMES, PandaModel
from sim_bridge.scenarios import make_scenario
from sim_bridge.teacher import HandTeacher, TeachingStyle, teaching_plan

__all__ = ["TeacherNode", "run"]

_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
_PARAMETERS: dict[str, tuple[object, str]] = {
    "scenarios": (["demo1"], "scenario presets to teach, one demonstration each"),
    "seed": (0, "seed of the teaching style; demonstration k uses seed + k"),
    "scenario_seed": (0, "the sim's seed (its random layout and camera noise), set with the scenario"),
    "update_rate": (200.0, "Hz (sim time) at which the hand's wrench is updated"),
    "recorder": ("/kp_recorder", "namespace of the recorder's start_demo, insert_here, finish_demo"),
    "gripper_service": ("/gripper/command", "std_srvs/SetBool of the gripper"),
    "sim_node": ("/sim_bridge", "the sim node, whose scenario parameter and reset service are used"),
    "reset_sim": (True, "set the sim's scenario and reset it before each demonstration"),
    "service_timeout": (10.0, "s to wait for a service before giving up"),
}


class TeachingFailed(RuntimeError):
    """The session cannot go on (a missing or refusing service, a bad parameter)."""


class TeacherNode(Node):
    """Teaches the ``scenarios`` one after the other; :attr:`finished` and :attr:`failure` tell how it ended."""

    def __init__(self):
        super().__init__("sim_teacher")
        for name, (default, description) in _PARAMETERS.items():
            self.declare_parameter(name, default, ParameterDescriptor(description=description))
        for name, default in asdict(TeachingStyle()).items():
            value = [float(v) for v in default] if isinstance(default, tuple) else default
            self.declare_parameter(f"style.{name}", value)
        self.style = self._style()
        if not self.get_parameter("update_rate").value > 0:
            raise ValueError("update_rate: must be positive")
        self.scenarios = list(self.get_parameter("scenarios").value)
        self._scenario_seed = self.get_parameter("scenario_seed").value
        for name in self.scenarios:
            make_scenario(name)  # fails early on an unknown name
        self.model = PandaModel()
        self._wrench_pub = self.create_publisher(WrenchStamped, "/sim/hand_wrench", _QOS)
        self.create_subscription(JointState, "/joint_states", self._on_state, _QOS)
        recorder, sim = self.get_parameter("recorder").value.rstrip("/"), self.get_parameter("sim_node").value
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
        self._teacher: HandTeacher | None = None
        self._demo = -1
        self._last_stamp = -1.0
        self._reset_stamp: float | None = None
        self._next_update = 0.0
        self.finished = False
        self.failure: str | None = None
        self._created = time.monotonic()
        self.create_timer(0.01, self._service_calls)
        self._next_demo()

    def _style(self) -> TeachingStyle:
        values = {}
        for item in fields(TeachingStyle):
            value = self.get_parameter(f"style.{item.name}").value
            values[item.name] = tuple(value) if isinstance(value, (list, tuple, np.ndarray)) else value
        return TeachingStyle(**values)

    # ------------------------------------------------------------------ the session
    def _next_demo(self) -> None:
        self._demo += 1
        self._teacher = None
        if self._demo == len(self.scenarios):
            self.finished = True
            self.get_logger().info(f"taught {len(self.scenarios)} demonstration(s)")
            return
        name = self.scenarios[self._demo]
        self.get_logger().info(f"demonstration {self._demo + 1}/{len(self.scenarios)}: scenario {name!r}")
        if self.get_parameter("reset_sim").value:
            parameters = [Parameter(name="scenario", value=ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                                          string_value=name)),
                          Parameter(name="seed", value=ParameterValue(type=ParameterType.PARAMETER_INTEGER,
                                                                      integer_value=self._scenario_seed))]
            self._calls.append(("set_parameters", SetParameters.Request(parameters=parameters)))
            self._calls.append(("reset", Trigger.Request()))
        else:
            self._reset_stamp = float("inf")

    def _start_teacher(self) -> None:
        scenario = make_scenario(self.scenarios[self._demo], self._scenario_seed)
        seed = self.get_parameter("seed").value + self._demo
        self._teacher = HandTeacher(teaching_plan(scenario), self.style, seed=seed, model=self.model)
        self._next_update = 0.0

    def _on_state(self, message: JointState) -> None:
        stamp = message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec
        if list(message.name) != list(JOINT_NAMES):
            self.get_logger().warn("joint states with unexpected names ignored", throttle_duration_sec=1.0)
            return
        if self._teacher is None and self._reset_stamp is not None and not self._calls and self._pending is None:
            if stamp <= self._reset_stamp:  # the first state after the reset (time went back)
                self._start_teacher()
        self._last_stamp = stamp
        if self._teacher is None or self._teacher.done or stamp < self._next_update:
            return
        self._next_update = stamp + 1.0 / self.get_parameter("update_rate").value
        command = self._teacher.update(stamp, message.position, message.velocity)
        self._publish_wrench(message.header.stamp, command.force, command.torque)
        for event in command.events:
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
            raise TeachingFailed(f"no /joint_states from the sim after {waited:.1f} s")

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
        elif not response.success:
            raise TeachingFailed(f"{self._service_clients[name].srv_name} failed: {response.message}")
        if name == "reset":
            self._reset_stamp = self._last_stamp
        self.get_logger().debug(f"{self._service_clients[name].srv_name}: {getattr(response, 'message', 'ok')}")

    def _issue_next(self) -> None:
        if self._pending is not None or not self._calls:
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
