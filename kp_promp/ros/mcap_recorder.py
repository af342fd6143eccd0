"""mcap_recorder: record topics to an MCAP bag that rosbag2, Foxglove and mcap tools read.

Usage::

    mcap_recorder [-o OUTPUT] [TOPIC ...] [--exclude REGEX] [--compression zstd|lz4|none]
                  [--chunk-size BYTES] [--ros-args -p name:=value ...]

Parameters (defaults in ``config/mcap_recorder.yaml``; command line options win):

- ``output`` (string, ``""``): ``*.mcap`` for one file; otherwise a directory in which a rosbag2
  bag directory ``rosbag2_YYYY_MM_DD-HH_MM_SS`` (``<name>_0.mcap`` + ``metadata.yaml``) is created.
  Empty: the current directory.
- ``topics`` (string array, unset): topics to record; unset (or empty) records every topic
  discovered except hidden ones (a name part starting with ``_``).
- ``exclude_regex`` (string, ``""``): topics matching it (``re.search``) are not recorded.
- ``compression`` (``zstd``): chunk compression, ``zstd``, ``lz4`` or ``none`` (rosbag2's default).
- ``chunk_size`` (int, 786432): uncompressed chunk size in bytes.
- ``queue_depth`` (int, 0): history of each subscription: keep last ``queue_depth``; 0 keeps all.
- ``discovery_period`` (double, 0.5 s): how often the graph is searched for new topics.
- ``flush_period`` (double, 5.0 s): a chunk is closed at least this often, so a crash loses at most
  that much; 0 closes chunks only when full (as rosbag2).
- ``derived_channels`` (bool, true): also write what Foxglove and RViz need to draw the robot, the
  objects and the skill, derived from the recorded messages (:mod:`kp_promp.ros.visualization`):
  ``/tf`` (forward kinematics of the recorded joint states, the task frames from their poses),
  ``/tf_static``, ``robot_description``, the scene's, the model's and the taught key positions'
  markers and the tracking error. While it is on, topics of those names are not recorded from the
  graph (warned once); on a full ROS 2 install with ``robot_state_publisher`` set it false and
  record ``/tf``, ``/tf_static`` and ``robot_description`` from the graph instead.
- ``tf_divider`` (int, 10): ``/tf`` of the arm every n-th joint state (10: 100 Hz of 1 kHz states).
- ``scene`` (``drill``): the sim's objects the derived ``kp_viz/scene`` draws, one of
  ``drill``, ``peg_in_hole``, ``plate_pushing`` (:data:`kp_promp.ros.visualization.SCENES`);
  ``/tf`` gets the drill frame from ``drill/pose`` and the scene's frames from theirs (``plate``
  from ``plate/pose``).
- ``robot_meshes`` (``file``): mesh URIs of the derived ``robot_description``: ``file://`` paths of
  this install, ``box`` (boxes, drawn anywhere) or ``package`` (``package://``, unchanged).
- ``use_sim_time``: log times are then the /clock time, and recording starts at the first /clock
  (as ``ros2 bag record --use-sim-time``; also one of time 0, a sim that has just started).
- ``log_time`` (``receive``): ``receive`` logs a message at the time it is taken, the middleware's
  receive time (rosbag2's), or with ``use_sim_time`` the /clock time then (which may already be a
  few steps past the state's own time: the recorder takes a message when its thread gets to it).
  ``sim`` logs a message whose type begins with a ``std_msgs/Header`` (stamp not 0) or a time (a
  ``rosgraph_msgs/Clock``) at that stamp, and every other one at the newest /clock time received
  (read from the serialized /clock messages, without the node's time source, whose deserializing
  of a 1 kHz clock would slow a recorder down); recording starts at the first /clock. Log times
  and header stamps are then one clock exactly (the demo's bags). A topic stamped on another clock
  would have log times on that clock. Discovery runs on a steady timer either way, so a recorder
  also finds its topics while a lockstep sim's clock stands still.

Every parameter is read-only (:data:`PARAMETER_SPECS`): the file, the selection and the
subscriptions are set up at start-up, so a change at run time is refused rather than ignored. A
value out of range (``chunk_size:=0``, an ``exclude_regex`` that does not compile, ...) stops the
recorder at start-up with one line ``configuration error: ...`` and exit code 2. Topics given with
a relative name are resolved in the recorder's namespace.

QoS, on purpose: each topic is subscribed once its publishers are discovered, with the request that
matches all of their offers (rosbag2's adaptation): reliable only if every publisher is reliable,
transient local only if every publisher is (so latched topics deliver their last messages), and by
default keep all: whatever arrives waits in the subscription's queue for as long as this process
pauses (a chunk being compressed and written in the subscription callback, a disk stalled by other
writers, a loaded CPU), so nothing is dropped here, silently, as a full keep-last queue drops its
oldest message; the queue grows in memory instead, and is worked off. A message can then be lost
only in a publisher's own keep-last history (the publisher overwrote it before it reached this
process), which the middleware reports and the recorder warns about and counts ("lost in
transport"). A ``queue_depth`` > 0 bounds the memory at the price of such silent drops. A
publisher appearing later with a weaker offer is warned about (its messages cannot be received).

The subscriptions are served by a thread of their own (:class:`~kp_promp.ros.dedicated.DedicatedSubscriptions`,
topics taking turns), not by the node's executor, which spends some 0.15 ms per message on its wait
set: the robot's 1 kHz streams cost this process a fraction of that, so it keeps up on a loaded
machine (``benchmarks/bench_recorder.py``); the executor keeps discovery (which also polls the
messages lost in transport) and the flush timer. They take the serialized CDR bytes (``raw``),
which are written unchanged. Log
time is the middleware's receive timestamp (unless ``use_sim_time`` or ``log_time`` say otherwise)
and publish time the publisher's source timestamp (rosbag2 Jazzy). SIGINT and SIGTERM stop
recording, write what had arrived, close the file with its summary and index, report the messages
per topic (and any the middleware reported lost) and exit 0; after SIGKILL every chunk but the one
being filled is readable (see :mod:`kp_promp.ros.bag`).

From Python, in the caller's own context and executor::

    recorder = McapRecorder([Parameter("output", value="run.mcap"),
                             Parameter("topics", value=["/joint_states"])], context=context)
    executor.add_node(recorder)
    ...                                   # spin
    recorder.drain(); recorder.close(); recorder.destroy_node()
"""

from __future__ import annotations

import argparse
import re
import struct
import sys
import threading
import time
from collections import Counter
from datetime import datetime
from functools import partial
from pathlib import Path
from typing import Sequence

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rclpy.topic_endpoint_info import TopicEndpointInfo
from rosgraph_msgs.msg import Clock as ClockMessage

from kp_promp.ros.bag import DEFAULT_CHUNK_SIZE, BagWriter, adapt_request_to_offers, message_class
from kp_promp.ros.dedicated import DedicatedSubscriptions, Topic, serialized
from kp_promp.ros.node_cli import (ConfigurationError, cli_parameter_overrides, declare_tool_parameters,
                                   regex_problem, stop_on_signals, string_list_parameter)
from kp_promp.ros.parameters import Spec
from kp_promp.ros.visualization import MESHES, SCENES, BagSink, DerivedChannels

GATHER = 0.002  # s between the subscriptions' wakes: 2-4 messages each at the robot's rates (a third less CPU)
DRAIN_SECONDS = 60.0  # after a stop signal, a hang guard of the drain (a loaded machine can take seconds to work
#                      off its backlog)
DRAIN_QUIET = 0.05  # s: a topic none of whose messages arrived for this long is through (what was in flight is in)


def _topics_problem(topics: list[str]) -> str | None:
    empty = [t for t in topics if not t.strip()]
    return f"an empty topic name in {topics}" if empty else None


#: The parameters (docs/design.md, mcap_recorder); config/mcap_recorder.yaml holds the same defaults.
PARAMETER_SPECS: dict[str, Spec] = {
    "output": Spec("", "*.mcap: one file; otherwise a directory that receives a rosbag2 bag directory; "
                       "empty: the current directory", read_only=True),
    "exclude_regex": Spec("", "topics matching it (re.search) are not recorded", read_only=True,
                          check=regex_problem, constraints="a Python regular expression"),
    "compression": Spec("zstd", "chunk compression", choices=("zstd", "lz4", "none"), read_only=True),
    "chunk_size": Spec(DEFAULT_CHUNK_SIZE, "bytes of uncompressed chunk (rosbag2's 768 KiB)", low=1,
                       high=2**30, read_only=True),
    "queue_depth": Spec(0, "history of each subscription: keep last this many; 0: keep all (nothing dropped "
                           "here however long the recorder pauses)", low=0, high=1_000_000, read_only=True),
    "discovery_period": Spec(0.5, "s between searches for new topics", low=0.0, low_open=True, high=3600.0,
                             read_only=True),
    "flush_period": Spec(5.0, "s: a chunk is closed at least this often; 0: only when full", low=0.0,
                         high=3600.0, read_only=True),
    "derived_channels": Spec(True, "also write /tf, /tf_static, robot_description and markers derived from the "
                                   "recorded messages (kp_promp.ros.visualization); false: record the graph's",
                             read_only=True),
    "tf_divider": Spec(10, "derived /tf of the arm every n-th joint state (1: every one)", low=1, high=100_000,
                       read_only=True),
    "log_time": Spec("receive", "receive: when the message is taken (receive time, or the /clock time with "
                                "use_sim_time); sim: at its header stamp if it has one (not 0), else at the newest "
                                "/clock time", choices=("receive", "sim"), read_only=True),
    "scene": Spec("drill", "the sim's objects drawn in the derived kp_viz/scene "
                           "(kp_promp.ros.visualization.SCENES); the poses of its frames become transforms",
                  choices=tuple(SCENES), read_only=True),
    "robot_meshes": Spec("file", "mesh URIs of the derived robot_description: file:// paths of this install, "
                                 "boxes, or package:// as in the URDF", choices=MESHES, read_only=True),
}
#: String lists without a default: unset records every topic.
LIST_PARAMETERS = {"topics": ("topics to record; unset or empty: every discovered topic but hidden ones",
                              _topics_problem)}


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mcap_recorder", description="Record ROS 2 topics to MCAP.")
    parser.add_argument("topics", nargs="*", help="topics to record (default: all)")
    parser.add_argument("-o", "--output", help="output .mcap file or directory")
    parser.add_argument("--exclude", dest="exclude_regex", help="regular expression of topics not to record")
    parser.add_argument("--compression", choices=["zstd", "lz4", "none"])
    parser.add_argument("--chunk-size", dest="chunk_size", type=int, help="chunk size in bytes")
    return parser


def bag_path(output: str, now: datetime) -> Path:
    """Where to record: ``output`` if it names a .mcap file, else a timestamped bag directory in it."""
    if output.endswith(".mcap"):
        return Path(output)
    return Path(output or ".") / now.strftime("rosbag2_%Y_%m_%d-%H_%M_%S")


#: First field types whose stamp :func:`header_stamp` reads (``rosgraph_msgs/Clock`` begins with a time).
STAMP_TYPES = ("std_msgs/Header", "builtin_interfaces/Time")


def header_stamp(data: bytes) -> int:
    """The stamp (ns) of a serialized message that begins with a std_msgs/Header or a time; 0 if too short.

    CDR: a 4-byte encapsulation header (its second byte 1 for little endian), then the stamp's
    ``int32 sec`` and ``uint32 nanosec``.
    """
    if len(data) < 12:
        return 0
    sec, nanosec = struct.unpack_from("<iI" if data[1] & 1 else ">iI", data, 4)
    return max(sec * 1_000_000_000 + nanosec, 0)


def _is_hidden(topic: str) -> bool:
    return any(part.startswith("_") for part in topic.split("/"))


def _common_type_hash(infos: Sequence[TopicEndpointInfo]) -> str:
    """The publishers' type hash if they agree (rosbag2 stores none otherwise)."""
    hashes = {str(info.topic_type_hash) for info in infos}
    return hashes.pop() if len(hashes) == 1 else ""


class McapRecorder(Node):
    """Subscribes to the selected topics as they appear and writes their messages to a bag."""

    def __init__(self, overrides: Sequence[Parameter] = (), context: Context | None = None):
        super().__init__("mcap_recorder", parameter_overrides=list(overrides), context=context)
        declare_tool_parameters(self, PARAMETER_SPECS, LIST_PARAMETERS)
        self._topics = {self.resolve_topic_name(t, only_expand=True) for t in string_list_parameter(self, "topics")}
        self._exclude = re.compile(self.get_parameter("exclude_regex").value or "(?!)")
        self._depth = self.get_parameter("queue_depth").value
        self._use_sim_time = self.get_parameter("use_sim_time").value
        self._sim_log = self.get_parameter("log_time").value == "sim"
        self._stamped: set[str] = set()  # recorded topics whose messages begin with a header or a time
        self._clock_ns = 0  # the newest /clock time (log_time sim)
        # a first /clock (its time may be 0: a sim that has just started) lets recording begin
        self._clock_seen = not (self._use_sim_time or self._sim_log)
        self._lock = threading.Lock()  # the writer: the subscriptions' thread writes, the executor adds and flushes
        self._dedicated: DedicatedSubscriptions | None = None  # from the first subscription on
        if self._use_sim_time or self._sim_log:
            self._subscribe(Topic(ClockMessage, "/clock", self._on_clock,
                                  QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT), raw=True))
        self._writer = BagWriter(bag_path(self.get_parameter("output").value, datetime.now()),
                                 compression=self.get_parameter("compression").value,
                                 chunk_size=self.get_parameter("chunk_size").value, logger=self.get_logger())
        self._derived = None
        if self.get_parameter("derived_channels").value:
            namespace = self.get_namespace().rstrip("/")
            self._derived = DerivedChannels(BagSink(self._writer), logger=self.get_logger(), ns=namespace,
                                            tf_divider=self.get_parameter("tf_divider").value,
                                            meshes=self.get_parameter("robot_meshes").value,
                                            scene=self.get_parameter("scene").value)
        self._recorded: dict[str, QoSProfile] = {}  # topic: the request subscribed with
        self._ignored: set[str] = set()  # topics warned about once and not recorded
        self._lost: Counter = Counter()
        self._started = time.monotonic()
        self.get_logger().info(f"Recording to {self._writer.path} "
                               f"({'all topics' if not self._topics else ', '.join(sorted(self._topics))})")
        steady = Clock(clock_type=ClockType.STEADY_TIME)  # not the sim's clock, which may stand still
        self._timers = [self.create_timer(self.get_parameter("discovery_period").value, self._discover, clock=steady)]
        flush_period = self.get_parameter("flush_period").value
        if flush_period > 0:
            flush = serialized(self._lock, self._writer.flush)
            self._timers.append(self.create_timer(flush_period, flush, clock=steady))
        self._discover()

    @property
    def message_counts(self) -> dict[str, int]:
        """Messages written so far, per recorded topic."""
        return self._writer.message_counts

    # discovery -------------------------------------------------------------------------------

    def _wanted(self, topic: str) -> bool:
        if self._exclude.search(topic):
            return False
        return topic in self._topics if self._topics else not _is_hidden(topic)

    def _discover(self) -> None:
        """Report messages lost in transport; subscribe to every wanted topic that has publishers and is not
        recorded yet."""
        self._report_lost()
        if not self._clock_seen:
            self.get_logger().info("use_sim_time is set: waiting for /clock before recording",
                                   throttle_duration_sec=5.0)
            return
        for topic, types in self.get_topic_names_and_types():
            if topic in self._recorded:
                self._warn_weaker_offers(topic)
            elif topic not in self._ignored and self._wanted(topic):
                if self._derived is not None and topic in self._derived.topics.values():
                    self._ignore(topic, "derived_channels writes it (set derived_channels:=false to record it)")
                else:
                    self._try_subscribe(topic, types)

    def _ignore(self, topic: str, reason: str) -> None:
        self._ignored.add(topic)
        self.get_logger().warning(f"Not recording {topic}: {reason}")

    def _try_subscribe(self, topic: str, types: list[str]) -> None:
        infos = self.get_publishers_info_by_topic(topic)
        if not infos:
            return  # only subscribers so far: the type and the offers come with a publisher
        if len(types) != 1:
            self._ignore(topic, f"it has several types {types}")
            return
        try:
            msg_type = message_class(types[0])
        except TypeError as error:
            self._ignore(topic, str(error))
            return
        offers = [info.qos_profile for info in infos]
        if next(iter(msg_type.get_fields_and_field_types().values()), None) in STAMP_TYPES:
            self._stamped.add(topic)
        with self._lock:
            self._writer.add_topic(topic, types[0], offers, _common_type_hash(infos))
        qos = adapt_request_to_offers(offers, self._depth)
        self._subscribe(Topic(msg_type, topic, partial(self._on_message, topic), qos, raw=True, with_info=True,
                              count_lost=True))
        self._recorded[topic] = qos
        self.get_logger().info(f"Subscribed to {topic} ({types[0]}, {qos.reliability.name.lower()}, "
                               f"{qos.durability.name.lower()})")

    def _warn_weaker_offers(self, topic: str) -> None:
        """Warn once if a publisher appeared whose offer our subscription cannot match."""
        if topic in self._ignored:
            return
        requested = self._recorded[topic]
        for info in self.get_publishers_info_by_topic(topic):
            offer = info.qos_profile
            if (requested.reliability == ReliabilityPolicy.RELIABLE
                    and offer.reliability == ReliabilityPolicy.BEST_EFFORT) or (
                    requested.durability == DurabilityPolicy.TRANSIENT_LOCAL
                    and offer.durability == DurabilityPolicy.VOLATILE):
                self._ignored.add(topic)
                self.get_logger().warning(
                    f"A new publisher of {topic} ({info.node_namespace.rstrip('/')}/{info.node_name}) offers "
                    f"{offer.reliability.name.lower()}/{offer.durability.name.lower()}, incompatible with the "
                    f"recording subscription: its messages will not be recorded")
                return

    # messages --------------------------------------------------------------------------------

    def _subscribe(self, topic: Topic) -> None:
        if self._dedicated is None:
            self._dedicated = DedicatedSubscriptions(self, [topic], self._lock, ordered=False, gather=GATHER)
        else:
            self._dedicated.add(topic)

    def _on_clock(self, data: bytes) -> None:
        self._clock_seen = True  # (with use_sim_time alone, the node's time source keeps the clock)
        if self._sim_log:
            self._clock_ns = header_stamp(data)

    def _on_message(self, topic: str, data: bytes, info: dict) -> None:
        if self._sim_log:
            logged = (header_stamp(data) if topic in self._stamped else 0) or self._clock_ns
        else:
            logged = self.get_clock().now().nanoseconds if self._use_sim_time else info["received_timestamp"]
        self._writer.write(topic, data, logged, info["source_timestamp"])
        if self._derived is not None and topic in self._derived.inputs:
            self._derived.on_message(topic, data, logged)

    def _report_lost(self) -> None:
        for topic, count in (self._dedicated.lost_messages() if self._dedicated is not None else {}).items():
            self._lost[topic] += count
            self.get_logger().warning(f"{count} messages of {topic} lost in transport")

    # shutdown --------------------------------------------------------------------------------

    def drain(self, stopped_ns: int | None = None) -> None:
        """Stop taking messages, then write every one received before the stop (``stopped_ns``, system
        clock; default now): per topic, until one received later comes or none for DRAIN_QUIET."""
        stopped_ns = time.time_ns() if stopped_ns is None else stopped_ns
        for timer in self._timers:
            self.destroy_timer(timer)
        if self._dedicated is not None:
            self._dedicated.drain(stopped_ns, DRAIN_QUIET, DRAIN_SECONDS)

    def close(self) -> None:
        """Stop the subscriptions, close the bag (summary, index, metadata) and report what was recorded."""
        if self._dedicated is not None:
            self._report_lost()
            self._dedicated.destroy()
        self._writer.close()
        counts = self.message_counts
        types = self._writer.topics
        lines = [f"  {topic}  {types[topic]}  {count}" + (f"  ({self._lost[topic]} lost in transport)"
                                                          if self._lost[topic] else "")
                 for topic, count in sorted(counts.items())]
        self.get_logger().info(
            f"Recorded {sum(counts.values())} messages on {len(counts)} topics in "
            f"{time.monotonic() - self._started:.1f} s to {self._writer.path}" + "".join("\n" + ln for ln in lines))


def main(argv: Sequence[str] | None = None) -> int:
    """Run the recorder until SIGINT or SIGTERM; 0 on a clean stop, 1 if recording failed, 2 on a bad parameter."""
    argv = list(sys.argv if argv is None else argv)
    overrides = cli_parameter_overrides(_parser(), argv)
    stop = stop_on_signals()
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    recorder = None
    try:
        recorder = McapRecorder(overrides)
        executor = SingleThreadedExecutor()
        executor.add_node(recorder)
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.1)
        recorder.drain(time.time_ns())
        return 0
    except ConfigurationError as error:
        rclpy.logging.get_logger("mcap_recorder").fatal(f"configuration error: {error}")
        return 2
    except (OSError, ValueError) as error:
        (recorder.get_logger() if recorder else rclpy.logging.get_logger("mcap_recorder")).error(
            f"Recording failed: {error}")
        return 1
    finally:
        if recorder is not None:
            recorder.close()
            recorder.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
