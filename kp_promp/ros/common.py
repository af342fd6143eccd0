"""What the kp_promp nodes share: QoS profiles, message conversions, parameters, ``main``.

QoS, chosen on purpose
----------------------
* :data:`LATCHED` (reliable, transient local, keep last 1): the model and the key
  positions, so that a node started later still receives the current one.
* :data:`RELIABLE` (reliable, volatile, keep last 10): joint states, commands, events;
  nothing of these may be lost in lockstep and on one host it costs nothing.
* :data:`SENSOR` (best effort, volatile, keep last 1): object poses from a camera, where
  a lost sample is replaced by the next one 33 ms later. It matches reliable and
  best-effort publishers alike.
"""

from __future__ import annotations

import sys
import time
from functools import lru_cache
from typing import Callable, Mapping

import numpy as np
from numpy.typing import NDArray
import rclpy
from geometry_msgs.msg import Pose as PoseMsg
from geometry_msgs.msg import PoseStamped
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from kp_promp.robot import BASE_FRAME, PANDA_NAMES, FrankaNames
from kp_promp.ros.parameters import Spec
from kp_promp.runtime import CPU_LATENCIES, CpuLatencyRequest, check_cpu_affinity, pin_process, request_cpu_latency
from kp_promp.transforms import Pose
from kp_promp.validation import plausible_position

__all__ = ["EVENT_LOG", "LATCHED", "RELIABLE", "SENSOR", "STREAM", "ArmState", "ThrottledLog", "arm_state",
           "declare_parameters", "stamp_seconds", "frame_pose_from_msg", "pose_from_msg", "pose_to_msg", "run_node"]

LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
#: The torque commands' publisher: as ``RELIABLE`` with a history of 1000, so that a reader that falls behind
#: (a bag recorder taking messages in Python beside a lockstep loop that runs faster than real time) has a
#: second of slack before the samples it has not taken yet are overwritten (Fast DDS delivers them from the
#: writer's history; with 10 a loaded test run lost 140 of 16 000 commands in one bag). Only there: with the same
#: for the sim's joint states, the scripted teacher (it takes them in Python) missed a key position in the one
#: end-to-end run tried (not analysed further).
STREAM = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
#: Events, kept as rcl keeps ``/rosout``: a subscriber that matches late (a bag started just before a
#: session: the publisher's side of a match can take a discovery round of seconds) still receives the
#: last 100 events of the past 10 s; volatile subscribers get no history.
EVENT_LOG = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL, lifespan=Duration(seconds=10))
SENSOR = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                    durability=DurabilityPolicy.VOLATILE)


class ArmState:
    """The arm part of a JointState: ``q`` (7,), ``dq`` (7,), finger width (m), stamp (s)."""

    __slots__ = ("q", "dq", "finger_width", "stamp")

    def __init__(self, q: np.ndarray, dq: np.ndarray, finger_width: float, stamp: float):
        self.q, self.dq, self.finger_width, self.stamp = q, dq, finger_width, stamp


def arm_state(message: JointState, names: FrankaNames = PANDA_NAMES) -> ArmState:
    """Validated arm state from a JointState, matched by joint name (any order) to ``names``.

    Raises ``ValueError`` naming what is wrong: a missing arm joint, lengths that do not
    match the names, non-finite values. Missing finger joints give a width of NaN.
    """
    received = tuple(message.name)
    if len(message.position) != len(received) or (len(message.velocity) not in (0, len(received))):
        raise ValueError(f"joint state: {len(received)} names but {len(message.position)} positions and "
                         f"{len(message.velocity)} velocities")
    arm, fingers = _joint_layout(received, names)
    position = np.asarray(message.position, dtype=float)
    velocity = np.asarray(message.velocity, dtype=float) if len(message.velocity) else np.zeros(len(received))
    q, dq = position[arm], velocity[arm]
    if not (np.isfinite(q).all() and np.isfinite(dq).all()):
        raise ValueError("joint state: non-finite position or velocity of an arm joint")
    width = float("nan") if fingers is None else float(position[fingers].sum())
    return ArmState(q, dq, width, stamp_seconds(message.header))


@lru_cache(maxsize=16)
def _joint_layout(received: tuple[str, ...], names: FrankaNames) -> tuple[NDArray, NDArray | None]:
    """Where in ``received`` the arm joints (7,) and the two finger joints (2,) are (None unless both are).

    A robot sends the same names in every message: this is worked out once per order of names
    (1 kHz), not per message. ValueError for a missing arm joint (not cached: raised every time).
    """
    index = {name: i for i, name in enumerate(received)}
    missing = [j for j in names.arm_joints if j not in index]
    if missing:
        raise ValueError(f"joint state: missing joints {missing}")
    fingers = [index[j] for j in names.finger_joints if j in index]
    arm = np.array([index[j] for j in names.arm_joints])
    arm.setflags(write=False)  # shared by every call with these names
    if len(fingers) != len(names.finger_joints):
        return arm, None
    finger_index = np.array(fingers)
    finger_index.setflags(write=False)
    return arm, finger_index


def stamp_seconds(header) -> float:
    """A std_msgs/Header's stamp in seconds."""
    return header.stamp.sec + 1e-9 * header.stamp.nanosec


def pose_from_msg(message: PoseMsg, name: str = "pose") -> Pose:
    """Validated :class:`Pose` (finite, unit quaternion) from a geometry_msgs/Pose."""
    p, o = message.position, message.orientation
    return Pose.create([p.x, p.y, p.z], [o.x, o.y, o.z, o.w], name)


def frame_pose_from_msg(message: PoseStamped, frame: str, base_frame: str = BASE_FRAME) -> Pose:
    """The pose of task frame ``frame`` from a PoseStamped in the robot's ``base_frame``, validated.

    Raises ``ValueError`` for another ``frame_id`` (there is no tf here), a bad pose or one
    farther than :data:`kp_promp.validation.MAX_POSITION_DISTANCE` from the base (no object a
    Panda works on is; the same bound as for positions in documents).
    """
    if message.header.frame_id not in ("", base_frame):
        raise ValueError(f"frame_id {message.header.frame_id!r}, expected {base_frame!r}")
    pose = pose_from_msg(message.pose, f"/{frame}/pose")
    plausible_position(pose.position, f"/{frame}/pose")
    return pose


def pose_to_msg(pose: Pose) -> PoseMsg:
    message = PoseMsg()
    message.position.x, message.position.y, message.position.z = (float(v) for v in pose.position)
    o = message.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in pose.orientation)
    return message


def declare_parameters(node: Node, parameters: Mapping[str, tuple[object, str]]) -> None:
    """Declare ``name -> (default, description)``; the YAML in config/ holds the same defaults."""
    for name, (default, description) in parameters.items():
        node.declare_parameter(name, default, ParameterDescriptor(description=description))


class ThrottledLog:
    """Warnings of one kind at most once per ``period`` seconds (steady clock), with counts."""

    def __init__(self, node: Node, period: float = 1.0):
        self.node, self.period = node, period
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warn(self, kind: str, message: str) -> None:
        now = time.monotonic()
        if now - self._last.get(kind, -np.inf) >= self.period:
            more = self._suppressed.pop(kind, 0)
            self.node.get_logger().warning(message + (f" ({more} more like this suppressed)" if more else ""))
            self._last[kind] = now
        else:
            self._suppressed[kind] = self._suppressed.get(kind, 0) + 1


#: The PM QoS request of the nodes with a 1 kHz thread (:func:`kp_promp.runtime.request_cpu_latency`)
CPU_LATENCY_SPEC = Spec(-1, "us: while the node runs, no CPU enters an idle state slower than this to wake from "
                            "(a PM QoS request on /dev/cpu_dma_latency, as cyclictest makes; 0: the CPUs poll "
                            "instead of halting, the fastest wake-up for the 1 kHz thread, and the most power); it "
                            "holds for the whole machine; -1: no request. Not permitted by the system: a warning",
                        low=CPU_LATENCIES[0], high=CPU_LATENCIES[1], read_only=True)


#: The CPUs of a node with a 1 kHz thread (:func:`kp_promp.runtime.pin_process`)
CPU_AFFINITY_SPEC = Spec([], "CPU numbers that every thread of the node's process runs on (the middleware's too), "
                             "as ros2_control's cpu_affinity: a core of its own (isolcpus) keeps other 1 kHz "
                             "processes off the cycle's CPU and caches; empty: any CPU. Not permitted (a CPU "
                             "outside the process's set): a warning", check=check_cpu_affinity, read_only=True,
                         empty_kind=Parameter.Type.INTEGER_ARRAY)


def pin_node(node: Node, cpus: list[int]) -> None:
    """Pin the node's process to ``cpus`` (:data:`CPU_AFFINITY_SPEC`), or warn why not."""
    problem = pin_process(cpus)
    if problem is not None:
        node.get_logger().warning(f"cpu_affinity: {problem}; the process runs on any CPU")
    elif cpus:
        node.get_logger().info(f"every thread of this process runs on CPUs {sorted(set(cpus))}")


def hold_cpu_latency(node: Node, microseconds: int) -> CpuLatencyRequest | None:
    """The node's PM QoS request (:data:`CPU_LATENCY_SPEC`; close it with the node), or None after a
    warning saying why not (or for -1)."""
    request, problem = request_cpu_latency(microseconds)
    if problem is not None:
        node.get_logger().warning(f"{problem}; the CPUs may halt between cycles (slower wake-ups)")
    elif request is not None:
        node.get_logger().info(f"CPU wake-up latency held at {microseconds} us while this node runs")
    return request


def run_node(factory: Callable[[], Node], name: str, argv: list[str] | None = None) -> int:
    """Run one node until SIGINT/SIGTERM: exit code 0; 2 when it cannot be configured."""
    from kp_promp.runtime import single_threaded_blas
    _blas = single_threaded_blas()  # noqa: F841  (small matrices: see kp_promp.runtime)
    rclpy.init(args=list(sys.argv if argv is None else argv))
    node = None
    # before the node: a signal that shuts the context down while the node is made (rclpy's handler) must not
    # find an executor half made (its finaliser then prints a traceback)
    executor = SingleThreadedExecutor()
    try:
        try:
            node = factory()
        except (ValueError, ParameterException) as error:  # only construction: callbacks never raise
            rclpy.logging.get_logger(name).fatal(f"configuration error: {error}")
            return 2
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RuntimeError:  # rclpy's RCLError when a signal shuts the context down during a callback
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
