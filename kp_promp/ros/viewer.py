"""``kp_viewer``: the live view in Foxglove, a Foxglove WebSocket server (foxglove-sdk) over the ROS graph.

Open Foxglove, *Open connection*, *Foxglove WebSocket*, ``ws://127.0.0.1:8765`` (parameters ``host``,
``port``), and import the layout ``docs/foxglove/kp_promp.json``. The server speaks the Foxglove
WebSocket protocol (subprotocol ``foxglove.sdk.v1``) and offers:

Channels
    * the ROS topics of ``topics`` (and ``<frame>/pose`` of every frame), forwarded as received:
      the CDR bytes with the type's ros2msg schema, subscribed once a publisher appears with the QoS
      that matches its offer (latched topics stay latched); by default the joint states, the drill
      pose, the recorder's key positions and events, the learner's model and mean path, the
      controller's reference, events and torques (``/effort_controller/commands``) and the sim's
      true drill pose;
    * the derived channels of :mod:`kp_promp.ros.visualization` from the same messages: ``/tf``
      (the arm and the fingers from ``joint_states``, the drill from ``drill/pose``),
      ``/tf_static``, ``robot_description``, the scene's (the sim's objects of the task ``scene``:
      ``drill``, ``peg_in_hole`` or ``plate_pushing``; the poses of its frames, ``plate`` for the
      plate, are forwarded and drawn whatever ``frames`` says), the model's (key positions, mean
      path, 2-sigma tube) and the taught key positions' markers, the tracking error, each stamped
      with the time it was received.
    A client subscribing to a latched channel gets its last message at once.
Services
    ``kp_recorder/{start_demo,insert_here,finish_demo,discard_demo}``, ``kp_learner/learn`` and
    ``kp_controller/{start,stop}`` (``services``): std_srvs/srv/Trigger with ros2msg schemas and CDR
    encoding, each forwarded to the ROS service of that name, so that a person can teach, learn
    and run the skill from Foxglove's service-call panel. A request that is not CDR, a ROS service
    that is not there or does not answer within ``service_timeout`` is answered with a service
    call failure that says why.
Assets
    The meshes ``robot_description`` names (``package://example-robot-data/...`` by default,
    ``meshes``; also ``file://`` paths) under the Panda description's folder, for the Foxglove app
    or browser that fetches them through the server; nothing else is served.
Time
    Log times are the node's clock at reception, and the derived messages are stamped with them
    (kp_promp.ros.visualization, "one clock"); with ``use_sim_time`` that is sim time, as the sim's
    own stamps, and the server also broadcasts it (``time`` capability), so Foxglove's clock is the sim's.

Names are relative to the viewer's namespace (``/tf`` and ``/tf_static`` are global, as tf2 has
them). The controller's phase is in its events (``kp_controller/events``, a raw-message panel of the
layout): no node publishes it as a number to plot.
Bad input from a client (frames that are not the protocol, unknown operations, a malformed service
request) is answered with an error status by the SDK or a service call failure; other clients are
served on. Parameters (:data:`PARAMETER_SPECS`, defaults in ``config/kp_viewer.yaml``) are read-only
but ``service_timeout`` (read at each call): the server, its channels and services are set up at
start-up. A port in use or a bad value stops the node with ``configuration error``
(exit code 2).
"""

from __future__ import annotations

import re
import threading
import time
from collections import deque
from functools import partial
from typing import Any

import foxglove
from foxglove.websocket import Capability, ServerListener
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.serialization import serialize_message
from std_srvs.srv import Trigger

import msg_schemas
from kp_promp.ros.bag import adapt_request_to_offers, checked_definition, message_class
from kp_promp.ros.common import ThrottledLog, run_node
from kp_promp.ros.parameters import Spec, declare_parameters
from kp_promp.ros.recorder import frames_problem
from kp_promp.ros.visualization import MESHES, SCENES, DerivedChannels, mesh_file

__all__ = ["DEFAULT_SERVICES", "DEFAULT_TOPICS", "PARAMETER_SPECS", "ViewerNode", "main"]

DEFAULT_TOPICS = ["joint_states", "drill/pose", "kp_recorder/key_positions", "kp_recorder/events",
                  "kp_learner/model", "kp_learner/mean_path", "kp_controller/reference",
                  "kp_controller/phase", "kp_controller/events", "effort_controller/commands", "sim/drill/true_pose"]
DEFAULT_SERVICES = ["kp_recorder/start_demo", "kp_recorder/insert_here", "kp_recorder/finish_demo",
                    "kp_recorder/discard_demo", "kp_learner/learn", "kp_controller/start", "kp_controller/stop"]
TRIGGER = "std_srvs/srv/Trigger"
SUBSCRIPTION_DEPTH = 10
LATCH_RESEND_PERIOD = 0.05  # s (steady): latched messages for new subscribers, sim time to the clients


_NAME = re.compile(r"/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*")


def _names_problem(names: list[str]) -> str | None:
    bad = [n for n in names if not _NAME.fullmatch(n)]
    return f"{bad[0]!r} is not a ROS topic or service name" if bad else None


#: The parameters (docs/design.md, kp_viewer); config/kp_viewer.yaml holds the same defaults.
PARAMETER_SPECS: dict[str, Spec] = {
    "host": Spec("127.0.0.1", "address the Foxglove WebSocket server listens on", read_only=True,
                 check=lambda v: None if v.strip() else "must name an address"),
    "port": Spec(8765, "TCP port of the server; 0: any free port (logged)", low=0, high=65535, read_only=True),
    "topics": Spec(DEFAULT_TOPICS, "ROS topics forwarded to Foxglove (and read for the derived channels)",
                   read_only=True, check=_names_problem, constraints="ROS names"),
    "frames": Spec(["drill"], "task frames: <frame>/pose is forwarded and drawn as the tf frame <frame>",
                   read_only=True, check=frames_problem, constraints="names [A-Za-z_][A-Za-z0-9_]*"),
    "services": Spec(DEFAULT_SERVICES, "std_srvs/Trigger services offered as Foxglove services", read_only=True,
                     check=_names_problem, constraints="ROS names"),
    "tf_divider": Spec(10, "/tf of the arm every n-th joint state (1: every one)", low=1, high=100_000,
                       read_only=True),
    "meshes": Spec("package", "mesh URIs of robot_description: package:// (served by the viewer), file:// "
                              "paths of this install, or boxes", choices=MESHES, read_only=True),
    "scene": Spec("drill", "the sim's objects drawn in kp_viz/scene (kp_promp.ros.visualization.SCENES); its "
                           "frames are added to frames", choices=tuple(SCENES), read_only=True),
    "service_timeout": Spec(10.0, "s a forwarded service call waits for the ROS service's answer", low=0.0,
                            low_open=True, high=3600.0),
}


class _Sink:
    """The derived (and forwarded) channels as Foxglove channels; remembers the last latched message."""

    def __init__(self, context: foxglove.Context, logger: Any):
        self.context, self.logger = context, logger
        self.channels: dict[str, foxglove.Channel] = {}
        self.latched: dict[str, tuple[bytes, int]] = {}
        self._latched_topics: set[str] = set()
        self._lock = threading.Lock()

    def has(self, topic: str) -> bool:
        return topic in self.channels

    def add(self, topic: str, type_name: str, qos: QoSProfile) -> None:
        definition = checked_definition(type_name, self.logger)
        self.channels[topic] = foxglove.Channel(
            topic, message_encoding="cdr", context=self.context,
            schema=foxglove.Schema(name=type_name, encoding=definition.encoding, data=definition.text.encode()))
        if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL:
            self._latched_topics.add(topic)

    def write(self, topic: str, data: bytes, log_time: int) -> None:
        if topic in self._latched_topics:
            with self._lock:
                self.latched[topic] = (data, log_time)
        self.channels[topic].log(data, log_time=log_time)

    def resend(self, topic: str) -> None:
        with self._lock:
            last = self.latched.get(topic)
        if last is not None:
            self.channels[topic].log(last[0], log_time=last[1])


class _Listener(ServerListener):
    """Foxglove server events: a subscription to a latched channel asks for its last message (the others: the
    protocol's defaults)."""

    def __init__(self, sink: _Sink):
        self.sink = sink
        self.pending: deque[str] = deque()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        if channel.topic in self.sink.latched:
            self.pending.append(channel.topic)


class ViewerNode(Node):
    """See the module docstring."""

    def __init__(self):
        super().__init__("kp_viewer")
        declare_parameters(self, PARAMETER_SPECS)
        value = lambda name: self.get_parameter(name).value  # noqa: E731
        self._log = ThrottledLog(self)
        self._use_sim_time = bool(value("use_sim_time"))
        self._foxglove = foxglove.Context()
        self._sink = _Sink(self._foxglove, self.get_logger())
        self._derived = DerivedChannels(self._sink, logger=self.get_logger(), ns=self.get_namespace().rstrip("/"),
                                        tf_divider=value("tf_divider"), frames=[f for f in value("frames") if f],
                                        meshes=value("meshes"), static_period=0.0, scene=value("scene"))
        resolve = partial(self.resolve_topic_name, only_expand=True)
        self._wanted = list(dict.fromkeys(resolve(t) for t in [*value("topics"),
                                                               *(f"{f}/pose" for f in self._derived.frames)]))
        self._forwarded: dict[str, Any] = {}
        self._ignored: set[str] = set()
        services = [self.resolve_service_name(name, only_expand=True) for name in value("services")]
        self._trigger_clients = {name: self.create_client(Trigger, name) for name in services}
        self._listener = _Listener(self._sink)
        capabilities = [Capability.Services] + ([Capability.Time] if self._use_sim_time else [])
        try:
            self._server = foxglove.start_server(
                name="kp_viewer", host=value("host"), port=value("port"), capabilities=capabilities,
                server_listener=self._listener, supported_encodings=["cdr"], services=self._foxglove_services(),
                asset_handler=_asset, context=self._foxglove)
        except Exception as error:  # the SDK's FoxgloveError (a port in use, an address it cannot bind)
            raise ValueError(f"cannot serve on {value('host')}:{value('port')}: {error}") from None
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._viewer_timers = [self.create_timer(0.5, self._discover, clock=steady),
                               self.create_timer(LATCH_RESEND_PERIOD, self._tick, clock=steady)]
        self._derived.write_static(self._now())
        self._discover()
        self.get_logger().info(f"Foxglove WebSocket server on ws://{value('host')}:{self._server.port} "
                               f"(subprotocol foxglove.sdk.v1); topics {self._wanted}")

    @property
    def port(self) -> int:
        return self._server.port

    def close(self) -> None:
        """Stop the server (run_node calls this on shutdown)."""
        self._server.stop()

    def _now(self) -> int:
        return self.get_clock().now().nanoseconds

    # -- topics ------------------------------------------------------------------------------

    def _discover(self) -> None:
        """Subscribe to every wanted topic that has a publisher, with the QoS that matches its offers."""
        types = dict(self.get_topic_names_and_types())
        for topic in self._wanted:
            if topic in self._forwarded or topic in self._ignored or topic not in types:
                continue
            infos = self.get_publishers_info_by_topic(topic)
            if not infos:
                continue
            if len(types[topic]) != 1:
                self._ignored.add(topic)
                self.get_logger().warning(f"Not forwarding {topic}: it has several types {types[topic]}")
                continue
            if topic in self._derived.topics.values():
                self._ignored.add(topic)
                self.get_logger().warning(f"Not forwarding {topic}: the viewer derives it")
                continue
            type_name = types[topic][0]
            try:
                msg_type = message_class(type_name)
            except TypeError as error:
                self._ignored.add(topic)
                self.get_logger().warning(f"Not forwarding {topic}: {error}")
                continue
            qos = adapt_request_to_offers([info.qos_profile for info in infos], SUBSCRIPTION_DEPTH)
            self._sink.add(topic, type_name, qos)
            self._forwarded[topic] = self.create_subscription(
                msg_type, topic, partial(self._on_message, topic), qos, raw=True)
            self.get_logger().info(f"Forwarding {topic} ({type_name}, {qos.durability.name.lower()})")

    def _on_message(self, topic: str, data: bytes) -> None:
        log_time = self._now()
        self._sink.write(topic, data, log_time)
        if topic in self._derived.inputs:
            self._derived.on_message(topic, data, log_time)

    def _tick(self) -> None:
        while self._listener.pending:
            self._sink.resend(self._listener.pending.popleft())
        if self._use_sim_time and self._now() > 0:
            self._server.broadcast_time(self._now())

    # -- services ----------------------------------------------------------------------------

    def _foxglove_services(self) -> list[foxglove.Service]:
        def schema(part: str) -> foxglove.MessageSchema:
            name = f"{TRIGGER}_{part}"
            return foxglove.MessageSchema(encoding="cdr", schema=foxglove.Schema(
                name=name, encoding="ros2msg", data=msg_schemas.ros2msg_schema(name).encode()))

        service_schema = foxglove.ServiceSchema(TRIGGER, request=schema("Request"), response=schema("Response"))
        return [foxglove.Service(name, schema=service_schema, handler=partial(self._call, name))
                for name in self._trigger_clients]

    def _call(self, name: str, request: foxglove.ServiceRequest) -> bytes:
        """A Foxglove service call, on the SDK's thread: forward it to the ROS service and wait for its answer.

        Raises (the SDK answers the client with a service call failure of the message) for a
        request that is not CDR, a service that is not there or does not answer within
        ``service_timeout`` (both together).
        """
        payload = bytes(request.payload)
        # std_srvs/Trigger's request carries nothing; it must still be CDR: an encapsulation header
        # (0x00 0x00 big endian, 0x00 0x01 little endian, two option bytes), then at most padding
        if len(payload) < 4 or payload[0] != 0 or payload[1] not in (0, 1) or len(payload) > 12:
            self._log.warn("request", f"refused a malformed {name} request from client {request.client_id}")
            raise ValueError(f"malformed {TRIGGER} request: expected CDR (a 4-byte encapsulation header 00 01 00 00 "
                             f"and no data), got {len(payload)} bytes {payload[:12].hex(' ')}")
        client = self._trigger_clients[name]
        timeout = self.get_parameter("service_timeout").value
        deadline = time.monotonic() + timeout
        if not client.wait_for_service(timeout_sec=timeout):  # discovery of a service that just came up
            raise RuntimeError(f"the ROS service {name} is not available (waited {timeout:g} s)")
        answered = threading.Event()
        future = client.call_async(Trigger.Request())
        future.add_done_callback(lambda _: answered.set())
        if not answered.wait(max(0.0, deadline - time.monotonic())):
            client.remove_pending_request(future)
            raise TimeoutError(f"the ROS service {name} did not answer within {timeout:g} s")
        response = future.result()
        self.get_logger().info(f"{name} (from Foxglove client {request.client_id}): "
                               f"{'ok' if response.success else 'failed'}: {response.message}")
        return serialize_message(response)


def _asset(uri: str) -> bytes | None:
    """The meshes of the robot description, for a client that fetches them through the server."""
    path = mesh_file(uri)
    return None if path is None else path.read_bytes()


def main(argv: list[str] | None = None) -> int:
    return run_node(ViewerNode, "kp_viewer", argv)


if __name__ == "__main__":
    import sys
    sys.exit(main())
