"""kp_viewer as a real process, seen by a WebSocket client written here from the Foxglove protocol spec.

The client is not the SDK's: it follows the Foxglove WebSocket protocol specification (v1,
``docs/spec.md`` of foxglove/ws-protocol, which foxglove-sdk serves under the subprotocol
``foxglove.sdk.v1``): JSON text frames with an ``op``, binary frames with a one-byte opcode and
little-endian integers. ``websockets`` only does the RFC 6455 framing. Payloads are decoded with
mcap_ros2's CDR decoder from the schemas the server advertises. Around the viewer run a real
``kp_recorder`` and the MuJoCo sim (``sim_bridge``, real time: 1 kHz joint states, the camera's drill
poses) over Fast DDS.
"""

from __future__ import annotations

import json
import re
import struct
import time
import xml.etree.ElementTree as ElementTree
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray
from mcap_ros2._dynamic import generate_dynamic
from ros_testing import VENV_BIN
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from kp_promp import quaternion as quat
from kp_promp.robot import link_kinematics, panda_description_dir
from kp_promp.ros.common import LATCHED

SUBPROTOCOL = "foxglove.sdk.v1"
RECORDER_SERVICES = ["/kp_recorder/start_demo", "/kp_recorder/insert_here", "/kp_recorder/finish_demo",
                     "/kp_recorder/discard_demo"]
CDR_EMPTY = b"\x00\x01\x00\x00"  # a CDR little-endian encapsulation header and nothing: Trigger's request


class FoxgloveClient:
    """A Foxglove WebSocket client (the protocol spec's messages; ``websockets`` for the framing)."""

    def __init__(self, port: int):
        self.ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None, open_timeout=10,
                          legacy=True)
        self.closed = False  # by the server
        self.server_info: dict | None = None
        self.channels: dict[str, dict] = {}  # topic -> advertised channel
        self.services: dict[str, dict] = {}  # name -> advertised service
        self.statuses: list[dict] = []
        self.failures: dict[int, dict] = {}  # call id -> serviceCallFailure
        self.responses: dict[int, tuple[int, str, bytes]] = {}  # call id -> (service id, encoding, payload)
        self.assets: dict[int, tuple[int, str, bytes]] = {}  # request id -> (status, error, data)
        self.data: dict[int, list[tuple[int, bytes]]] = defaultdict(list)  # subscription id -> (log time, payload)
        self.subscriptions: dict[str, int] = {}
        self._next_id = 1

    def close(self) -> None:
        self.ws.close()

    def pump(self, timeout: float = 0.01) -> None:
        """Receive and file every frame that arrives within ``timeout``."""
        deadline = time.monotonic() + timeout
        while True:
            try:
                frame = self.ws.recv(timeout=max(0.0, deadline - time.monotonic()))
            except TimeoutError:
                return
            except ConnectionClosed:
                self.closed = True
                return
            self._file(frame)

    def _file(self, frame: str | bytes) -> None:
        if isinstance(frame, str):
            message = json.loads(frame)
            op = message["op"]
            if op == "serverInfo":
                self.server_info = message
            elif op == "advertise":
                self.channels.update({c["topic"]: c for c in message["channels"]})
            elif op == "advertiseServices":
                self.services.update({s["name"]: s for s in message["services"]})
            elif op == "status":
                self.statuses.append(message)
            elif op == "serviceCallFailure":
                self.failures[message["callId"]] = message
            return
        opcode = frame[0]
        if opcode == 0x01:  # Message Data: subscription id, log time, payload
            subscription, log_time = struct.unpack_from("<IQ", frame, 1)
            self.data[subscription].append((log_time, frame[13:]))
        elif opcode == 0x03:  # Service Call Response: service id, call id, encoding, payload
            service, call, length = struct.unpack_from("<III", frame, 1)
            self.responses[call] = (service, frame[13:13 + length].decode(), frame[13 + length:])
        elif opcode == 0x04:  # Fetch Asset Response: request id, status, error message, data
            request, status, length = struct.unpack_from("<IBI", frame, 1)
            self.assets[request] = (status, frame[10:10 + length].decode(), frame[10 + length:])

    def wait(self, predicate, timeout: float = 20.0, between=lambda: None) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            between()
            self.pump(0.02)
        return predicate()

    def _id(self) -> int:
        self._next_id += 1
        return self._next_id

    def subscribe(self, topic: str) -> int:
        subscription = self._id()
        self.ws.send(json.dumps({"op": "subscribe",
                                 "subscriptions": [{"id": subscription, "channelId": self.channels[topic]["id"]}]}))
        self.subscriptions[topic] = subscription
        return subscription

    def messages(self, topic: str) -> list[tuple[int, bytes]]:
        return self.data[self.subscriptions[topic]]

    def call(self, name: str, payload: bytes = CDR_EMPTY, encoding: str = "cdr", service_id: int | None = None) -> int:
        """Service Call Request (opcode 2): service id, call id, encoding, payload."""
        call = self._id()
        service_id = self.services[name]["id"] if service_id is None else service_id
        self.ws.send(b"\x02" + struct.pack("<III", service_id, call, len(encoding)) + encoding.encode() + payload)
        return call

    def fetch_asset(self, uri: str) -> int:
        request = self._id()
        self.ws.send(json.dumps({"op": "fetchAsset", "uri": uri, "requestId": request}))
        return request


def decoder(schema_name: str, schema: str):
    """mcap_ros2's CDR decoder of a type from its ros2msg schema text."""
    return generate_dynamic(schema_name, schema)[schema_name]


def channel_decoder(client: FoxgloveClient, topic: str):
    channel = client.channels[topic]
    assert (channel["encoding"], channel["schemaEncoding"]) == ("cdr", "ros2msg")
    return decoder(channel["schemaName"], channel["schema"])


def response_decoder(client: FoxgloveClient, name: str):
    response = client.services[name]["response"]
    assert (response["encoding"], response["schemaEncoding"]) == ("cdr", "ros2msg")
    return decoder(response["schemaName"], response["schema"])


class Spin:
    """Between a client's receives: this process's ROS callbacks (the test's subscriptions)."""

    def __init__(self, ros):
        self.ros = ros

    def step(self) -> None:
        self.ros.executor.spin_once(timeout_sec=0.0)


def start_viewer(launch, *args) -> tuple[object, int]:
    """The viewer as its console script (python -m before setup.py declares it) on a free port; its port."""
    command = ("kp_viewer",) if (VENV_BIN / "kp_viewer").exists() else ("python", "-m", "kp_promp.ros.viewer")
    viewer = launch(*command, "--ros-args", "-p", "port:=0", *args)
    deadline = time.monotonic() + 30.0
    while time.monotonic() < deadline:
        found = re.search(r"Foxglove WebSocket server on ws://127\.0\.0\.1:(\d+)", viewer.output())
        if found:
            return viewer, int(found.group(1))
        assert viewer.alive(), viewer.output()
        time.sleep(0.05)  # polling the log of a process we do not talk to otherwise
    raise AssertionError(f"the viewer did not start: {viewer.output()}")


@pytest.fixture
def teaching(ros, launch, tmp_path):
    """The sim (real time), a kp_recorder and the viewer."""
    recorder = launch("kp_recorder", "--ros-args", "-p", f"demo_dir:={tmp_path / 'demos'}",
                      "-p", "joint_state_timeout:=5.0", "-p", "frame_timeout:=5.0")
    viewer, port = start_viewer(launch, "-p", "tf_divider:=1", "-p", "service_timeout:=8.0")
    launch("sim_bridge", "--ros-args", "-p", "mode:=realtime")
    return recorder, viewer, port, Spin(ros)


def _transforms(message) -> dict[str, object]:
    return {t.child_frame_id: t for t in message.transforms}


def test_live_view_streams_transforms_and_teaches_through_foxglove_services(ros, teaching):
    recorder, viewer, port, spin = teaching
    client = FoxgloveClient(port)
    try:
        assert client.wait(lambda: client.server_info is not None, 10.0)
        assert "services" in client.server_info["capabilities"]
        assert client.wait(lambda: {"/tf", "/joint_states", "/robot_description"} <= set(client.channels)
                           and set(RECORDER_SERVICES) <= set(client.services), 30.0, spin.step), \
            (sorted(client.channels), sorted(client.services), viewer.output())
        for topic in ("/tf", "/robot_description", "/joint_states"):
            client.subscribe(topic)
        tf, joint_state = channel_decoder(client, "/tf"), channel_decoder(client, "/joint_states")

        def arm():
            return [(log_time, m) for log_time, m in ((t, tf(p)) for t, p in client.messages("/tf"))
                    if "panda_link1" in _transforms(m)]

        assert client.wait(lambda: len(arm()) >= 3 and client.messages("/robot_description"), 20.0, spin.step)

        # the transforms are the forward kinematics of the sim's joint states as the viewer forwards them:
        # each stamped and logged at the log time of its joint state
        joints, _, transforms = link_kinematics()
        states = {log_time: joint_state(p) for log_time, p in client.messages("/joint_states")}
        for log_time, message in arm()[-3:]:
            state = states[log_time]
            expected = {child: (t, r) for _, child, t, r in transforms(dict(zip(state.name, state.position)))}
            received = _transforms(message)
            assert set(received) == set(expected) == {"panda_link1", "panda_link2", "panda_link3", "panda_link4",
                                                      "panda_link5", "panda_link6", "panda_link7",
                                                      "panda_leftfinger", "panda_rightfinger"}
            for child, (translation, rotation) in expected.items():
                stamp, t = received[child].header.stamp, received[child].transform
                assert stamp.sec * 1_000_000_000 + stamp.nanosec == log_time
                assert np.allclose([t.translation.x, t.translation.y, t.translation.z], translation, atol=1e-12)
                assert np.allclose(quat.to_matrix([t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w]),
                                   rotation, atol=1e-12)
        description = channel_decoder(client, "/robot_description")(client.messages("/robot_description")[0][1]).data
        root = ElementTree.fromstring(description)
        assert {j.get("name") for j in root.findall("joint") if j.get("type") != "fixed"} == set(joints)

        # a mesh of the description, fetched through the server; nothing outside the description's folder
        mesh = next(root.iter("mesh")).get("filename")
        assets = [client.fetch_asset(mesh), client.fetch_asset("file:///etc/hostname")]
        assert client.wait(lambda: all(a in client.assets for a in assets), 10.0, spin.step)
        status, _, data = client.assets[assets[0]]
        package = "package://example-robot-data/"  # the viewer's default: the URDF's own URIs, served by it
        assert mesh.startswith(package)
        assert status == 0 and data == (panda_description_dir().parents[1] / mesh[len(package):]).read_bytes()
        assert client.assets[assets[1]][0] == 1

        # teach from Foxglove: start a demonstration and insert a key position through the viewer
        keys = []
        ros.node.create_subscription(PoseArray, "/kp_recorder/key_positions", keys.append, LATCHED)
        trigger = response_decoder(client, "/kp_recorder/insert_here")

        def call_through_viewer(name: str):
            call = client.call(name)
            assert client.wait(lambda: call in client.responses or call in client.failures, 20.0, spin.step), name
            assert call not in client.failures, client.failures[call]
            service, encoding, payload = client.responses[call]
            assert (service, encoding) == (client.services[name]["id"], "cdr")
            return trigger(payload)

        # the recorder's joint-state subscription can match after the viewer's (discovery on a loaded machine):
        # its refusal says so; ask again after each new state the viewer forwards (at most 50 times)
        for _ in range(50):
            answer = call_through_viewer("/kp_recorder/start_demo")
            if answer.success or "no joint state received yet" not in answer.message:
                break
            count = len(client.messages("/joint_states"))
            assert client.wait(lambda: len(client.messages("/joint_states")) > count, 10.0, spin.step)
        assert answer.success, ("/kp_recorder/start_demo", answer.message, recorder.output())
        answer = call_through_viewer("/kp_recorder/insert_here")
        assert answer.success, ("/kp_recorder/insert_here", answer.message, recorder.output())
        assert client.wait(lambda: keys and len(keys[-1].poses) == 1, 10.0, spin.step), recorder.output()
    finally:
        client.close()
    assert viewer.alive() and recorder.alive()


def test_bad_input_gets_an_error_and_the_viewer_serves_another_client(ros, teaching):
    _, viewer, port, spin = teaching
    bad = FoxgloveClient(port)
    assert bad.wait(lambda: bad.server_info is not None and "/kp_recorder/insert_here" in bad.services, 20.0,
                    spin.step), viewer.output()
    insert = bad.services["/kp_recorder/insert_here"]["id"]
    absent = bad.call("/kp_controller/start")  # no controller runs here: answered after service_timeout
    bad.ws.send("not json")
    bad.ws.send(json.dumps({"op": "noSuchOperation"}))
    bad.ws.send(b"\x7f\x00\x01")  # an unknown binary opcode
    bad.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": 9999}]}))
    calls = {"malformed": bad.call("/kp_recorder/insert_here", b"\x01"),  # not CDR
             "json": bad.call("/kp_recorder/insert_here", b"{}", encoding="json"),
             "unknown": bad.call("/kp_recorder/insert_here", service_id=insert + 1000)}
    assert bad.wait(lambda: len(bad.statuses) >= 4 and all(c in bad.failures for c in calls.values()), 20.0,
                    spin.step), (bad.statuses, bad.failures)
    assert all(status["level"] == 2 for status in bad.statuses)
    assert "malformed std_srvs/srv/Trigger request" in bad.failures[calls["malformed"]]["message"]
    assert "Unsupported encoding" in bad.failures[calls["json"]]["message"]
    assert "Unknown service" in bad.failures[calls["unknown"]]["message"]

    def serves(client: FoxgloveClient) -> None:
        """Another client gets transforms and the recorder's own answer through the viewer."""
        assert client.wait(lambda: client.server_info is not None and "/tf" in client.channels
                           and "/kp_recorder/discard_demo" in client.services, 20.0, spin.step)
        if "/tf" not in client.subscriptions:
            client.subscribe("/tf")
        count = len(client.messages("/tf"))
        assert client.wait(lambda: len(client.messages("/tf")) > count + 3, 20.0, spin.step)
        call = client.call("/kp_recorder/discard_demo")
        assert client.wait(lambda: call in client.responses, 20.0, spin.step), client.failures
        answer = response_decoder(client, "/kp_recorder/discard_demo")(client.responses[call][2])
        assert answer.success is False and "no demonstration" in answer.message  # the recorder's own answer

    good = FoxgloveClient(port)
    try:
        serves(good)  # while the bad client's call waits for a service that is not there
        bad.pump(0.05)
        assert absent not in bad.failures, "the other client was served only after the waiting call"
        assert bad.wait(lambda: absent in bad.failures, 20.0, spin.step)
        assert "/kp_controller/start is not available (waited 8 s)" in bad.failures[absent]["message"]
        assert not bad.responses
        # a frame RFC 6455 forbids (FIN, the reserved opcode 0x3, masked, empty): the server drops that connection
        bad.ws.socket.sendall(b"\x83\x80\x00\x00\x00\x00")
        assert bad.wait(lambda: bad.closed, 10.0, spin.step)
        serves(good)
    finally:
        good.close()
    assert viewer.alive()


def test_the_plate_scene_is_drawn_where_its_pose_puts_the_plate(ros, launch):
    """scene:=plate_pushing: the plate scene's markers, and the plate's pose (forwarded although ``frames`` is the
    default [drill]: the scene adds its frames) a transform of the frame the plate is drawn in."""
    from geometry_msgs.msg import PoseStamped

    from kp_promp.ros.common import RELIABLE
    from kp_promp.ros.visualization import SCENES
    viewer, port = start_viewer(launch, "-p", "scene:=plate_pushing")
    spin = Spin(ros)
    plates = ros.node.create_publisher(PoseStamped, "/plate/pose", RELIABLE)
    pose = PoseStamped()
    pose.header.frame_id, pose.pose.orientation.w = "panda_link0", 1.0
    pose.pose.position.x, pose.pose.position.y = 0.5, -0.2

    def publish():
        plates.publish(pose)
        spin.step()

    client = FoxgloveClient(port)
    try:
        assert client.wait(lambda: "/kp_viz/scene" in client.channels, 20.0, spin.step)
        client.subscribe("/kp_viz/scene")  # latched: its last message comes at once
        assert client.wait(lambda: client.messages("/kp_viz/scene"), 10.0, spin.step)
        scene = channel_decoder(client, "/kp_viz/scene")(client.messages("/kp_viz/scene")[-1][1])
        assert [(m.ns, m.type, m.header.frame_id) for m in scene.markers[1:]] == [
            (part.ns, part.kind, part.frame) for part in SCENES["plate_pushing"].parts]
        assert client.wait(lambda: "/tf" in client.channels, 20.0, publish), viewer.output()  # at the first pose
        client.subscribe("/tf")
        tf = channel_decoder(client, "/tf")

        def plate():
            return [_transforms(tf(p))["plate"] for _, p in client.messages("/tf") if "plate" in _transforms(tf(p))]

        assert client.wait(plate, 20.0, publish)
        transform = plate()[0]
        t = transform.transform.translation
        assert transform.header.frame_id == "panda_link0" and np.allclose([t.x, t.y, t.z], [0.5, -0.2, 0.0], atol=1e-12)
    finally:
        client.close()
    assert viewer.alive()


def test_a_bad_parameter_or_a_port_in_use_is_a_configuration_error(launch):
    command = ("kp_viewer",) if (VENV_BIN / "kp_viewer").exists() else ("python", "-m", "kp_promp.ros.viewer")
    bad = launch(*command, "--ros-args", "-p", "port:=70000")
    assert bad.popen.wait(30) == 2 and "configuration error" in bad.output() and "port" in bad.output()
    first, port = start_viewer(launch)
    second = launch(*command, "--ros-args", "-p", f"port:={port}")
    assert second.popen.wait(30) == 2, second.output()
    assert f"cannot serve on 127.0.0.1:{port}" in second.output()
    assert first.alive()


def _config_keys(cls) -> set[str]:
    """The JSON keys of one of the SDK's typed layout configs (foxglove.layouts, generated from Foxglove's schema)."""
    import dataclasses
    blank = cls.__new__(cls)
    for field in dataclasses.fields(cls):
        setattr(blank, field.name, None)
    return set(blank._to_dict())  # noqa: SLF001 (the SDK's own serialisation of the config)


def test_the_layout_is_a_foxglove_export_of_what_the_viewer_and_the_bags_offer():
    """docs/foxglove/kp_promp.json: Foxglove's export format, the SDK's config keys, our topics and services.

    The format (top-level keys, the mosaic of first/second/direction/splitPercentage, panels keyed
    ``Type!id``) is that of the layouts Foxglove exported for the foxglove-sdk examples; the panel
    types are those of Foxglove's panel catalog (3D, Plot, CallService, RawMessages); the configs'
    keys must be keys of foxglove-sdk's typed layout configs.
    """
    import foxglove.layouts as fl

    from kp_promp.ros import viewer
    from kp_promp.ros.bag import message_class
    from kp_promp.ros.visualization import derived_topics
    layout = json.loads((Path(__file__).resolve().parents[1] / "docs" / "foxglove" / "kp_promp.json").read_text())
    assert set(layout) == {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    panels = layout["configById"]

    def leaves(node):
        if isinstance(node, str):
            return [node]
        assert set(node) == {"first", "second", "direction", "splitPercentage"}
        assert node["direction"] in ("row", "column") and 0 < node["splitPercentage"] < 100
        return leaves(node["first"]) + leaves(node["second"])

    placed = leaves(layout["layout"])
    assert sorted(placed) == sorted(panels)
    kinds = {name.split("!")[0] for name in panels}
    assert kinds == {"3D", "Plot", "CallService", "RawMessages"}
    title = {"foxglovePanelTitle"}
    served = {f"/{topic}" for topic in viewer.DEFAULT_TOPICS} | set(derived_topics().values())
    fields = {topic: message_class(type_name).get_fields_and_field_types() for topic, type_name in (
        ("/effort_controller/commands", "std_msgs/msg/Float64MultiArray"),
        ("/kp_viz/tracking_error", "geometry_msgs/msg/Vector3Stamped"),
        ("/kp_controller/phase", "std_msgs/msg/Float64"),
        ("/kp_recorder/events", "std_msgs/msg/String"))}
    topic_keys = set().union(*(_config_keys(c) for c in (
        fl.BaseRendererRosMarkerTopicSettings, fl.BaseRendererUrdfTopicSettings, fl.BaseRendererPoseTopicSettings,
        fl.BaseRendererPosesTopicSettings)))
    services = set()
    for name, config in panels.items():
        kind = name.split("!")[0]
        if kind == "3D":
            assert set(config) <= _config_keys(fl.ThreeDeeConfig) | title
            assert set(config["cameraState"]) <= _config_keys(fl.ThreeDeeCameraState)
            assert set(config["scene"]) <= _config_keys(fl.BaseRendererSceneSettings)
            assert set(config["scene"]["transforms"]) <= _config_keys(fl.BaseRendererTransforms)
            assert config["followTf"] == "panda_link0"
            assert set(config["topics"]) <= served
            assert all(set(settings) <= topic_keys for settings in config["topics"].values())
            assert all(set(layer) <= _config_keys(fl.BaseRendererGridLayerSettings) | {"frameLocked"}
                       for layer in config["layers"].values())
            visible = {t for t, settings in config["topics"].items() if settings["visible"]}
            assert {"/robot_description", "/kp_viz/scene", "/kp_viz/model", "/kp_viz/key_positions"} <= visible
        elif kind == "Plot":
            assert set(config) <= _config_keys(fl.PlotConfig) | title
            for path in config["paths"]:
                assert set(path) <= _config_keys(fl.PlotSeries)
                topic, field, *rest = re.fullmatch(r"(/[^.]+)\.(\w+)(?:\[(\d)\]|\.(\w))?", path["value"]).groups()
                assert topic in served and field in fields[topic], path["value"]
        elif kind == "CallService":
            assert set(config) <= _config_keys(fl.ServiceCallConfig) | title
            assert json.loads(config["requestPayload"]) == {}
            services.add(config["serviceName"])
        else:
            assert set(config) <= _config_keys(fl.RawMessagesConfig) | title
            assert config["topicPath"].split(".")[0] in served
    assert services == {f"/{name}" for name in viewer.DEFAULT_SERVICES}
