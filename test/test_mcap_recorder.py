"""mcap_recorder as a separate process, fed over real DDS by the test's node."""

from __future__ import annotations

import signal
import threading
import time

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.duration import Duration
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, QoSProfile
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

import msg_schemas
from kp_promp.ros.bag import BagCorruptError, bag_summary, read_messages, read_raw, resolve_bag_file
from kp_promp.ros.mcap_player import McapPlayer
from kp_promp.ros.mcap_recorder import McapRecorder
from test_mcap_support import INTERFACE, as_plain, sample_messages

LATCHED = "/kp_recorder/key_positions"
ACKED = Duration(seconds=10)


def _publishers(ros, topics, qos_for=lambda topic: QoSProfile(depth=100)):
    samples = sample_messages(0)
    return {topic: ros.node.create_publisher(type(samples[topic]), topic, qos_for(topic)) for topic in topics}


def _wait_subscribed(ros, publishers, timeout=20.0):
    def missing():
        return [topic for topic, p in publishers.items() if p.get_subscription_count() == 0]

    assert ros.spin_until(lambda: not missing(), timeout), f"the recorder did not subscribe to {missing()}"


def _all_acked(publishers):
    assert all(p.wait_for_all_acked(ACKED) for p in publishers.values())


def test_recorded_file_decodes_to_the_published_values(ros, launch, tmp_path):
    path = tmp_path / "interface.mcap"
    publishers = _publishers(ros, INTERFACE, lambda topic: QoSProfile(
        depth=100, durability=DurabilityPolicy.TRANSIENT_LOCAL if topic == LATCHED else DurabilityPolicy.VOLATILE))
    started = time.time_ns()
    publishers[LATCHED].publish(sample_messages(0)[LATCHED])  # before the recorder exists: latched
    # what was published, exactly (the channels derived from it: test_visualization.py, test_integration.py)
    recorder = launch("mcap_recorder", "-o", str(path), *INTERFACE, "--ros-args", "-p", "flush_period:=0.0",
                      "-p", "derived_channels:=false")
    _wait_subscribed(ros, publishers)
    steps = range(1, 21)
    for i in steps:
        for topic, message in sample_messages(i).items():
            publishers[topic].publish(message)
    _all_acked(publishers)  # 20 per topic: within every history depth, nothing is overwritten
    assert recorder.stop(signal.SIGINT) == 0
    ended = time.time_ns()

    log = recorder.log_path.read_text()  # output() cannot be read after stop() (closed log)
    assert "Traceback" not in log and f"Recorded {len(INTERFACE) * 20 + 1} messages" in log
    for topic, type_name in INTERFACE.items():
        assert f"{topic}  {type_name}  {21 if topic == LATCHED else 20}" in log
    expected = {topic: [as_plain(sample_messages(i)[topic]) for i in ([0, *steps] if topic == LATCHED else steps)]
                for topic in INTERFACE}
    decoded = {topic: [] for topic in INTERFACE}
    with open(path, "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        for schema, channel, record, message in reader.iter_decoded_messages(log_time_order=False):
            decoded[channel.topic].append(as_plain(message))
            assert started <= record.publish_time <= record.log_time <= ended
    assert decoded == expected
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        assert (schema.name, schema.encoding, channel.message_encoding) == (INTERFACE[channel.topic], "ros2msg", "cdr")
        assert schema.data.decode() == msg_schemas.ros2msg_schema(schema.name)
        (offer,) = yaml.safe_load(channel.metadata["offered_qos_profiles"])
        assert (offer["reliability"], offer["durability"]) == (
            "reliable", "transient_local" if channel.topic == LATCHED else "volatile")
        assert set(offer) >= {"history", "depth", "deadline", "lifespan", "liveliness", "liveliness_lease_duration"}
        discovered = ros.node.get_publishers_info_by_topic(channel.topic)[0].topic_type_hash
        assert channel.metadata["topic_type_hash"] == str(discovered)
    for topic in INTERFACE:
        assert [m.sequence for m in read_raw(path, [topic])] == list(range(1, len(expected[topic]) + 1))


def test_sigterm_closes_a_bag_directory_cleanly_with_every_topic_but_the_excluded(ros, launch, tmp_path):
    publishers = {topic: ros.node.create_publisher(String, topic, 100) for topic in ("/recorded/a", "/ignored/b")}
    recorder = launch("mcap_recorder", "-o", str(tmp_path), "--exclude", "^/ignored",
                      "--ros-args", "-p", "discovery_period:=0.2")
    _wait_subscribed(ros, {"/recorded/a": publishers["/recorded/a"]})
    for i in range(50):
        for publisher in publishers.values():
            publisher.publish(String(data=str(i)))
    _all_acked(publishers)
    assert publishers["/ignored/b"].get_subscription_count() == 0
    assert recorder.stop(signal.SIGTERM) == 0

    (bag_dir,) = tmp_path.glob("rosbag2_*")
    assert (bag_dir / "metadata.yaml").is_file()
    summary = bag_summary(resolve_bag_file(bag_dir))
    assert summary.complete and summary.topics["/recorded/a"].message_count == 50
    assert "/ignored/b" not in summary.topics
    with open(resolve_bag_file(bag_dir), "rb") as stream:
        assert make_reader(stream).get_summary().statistics.message_count == summary.message_count
    assert [m.data for _, m, _ in read_messages(bag_dir, ["/recorded/a"])] == [str(i) for i in range(50)]


def test_sigkill_leaves_everything_but_the_unfinished_chunk_readable(ros, launch, tmp_path):
    path, chunk_size, count = tmp_path / "killed.mcap", 16 * 1024, 600
    publisher = ros.node.create_publisher(JointState, "/joint_states", 1000)
    recorder = launch("mcap_recorder", "-o", str(path), "/joint_states", "--chunk-size", str(chunk_size),
                      "--ros-args", "-p", "flush_period:=0.0")
    _wait_subscribed(ros, {"/joint_states": publisher})
    messages = [JointState(name=["a", "b"], position=[float(i), 0.5]) for i in range(count)]
    for message in messages:
        publisher.publish(message)
    _all_acked({"/joint_states": publisher})
    ros.spin_for(1.0)  # acknowledged is received; give the callbacks time to have written them
    assert recorder.kill() == -signal.SIGKILL

    summary = bag_summary(path)
    assert not summary.complete and "truncated" in summary.problems[0]
    recovered = [m.position[0] for _, m, _ in read_messages(path, ["/joint_states"], strict=False)]
    assert recovered == [float(i) for i in range(len(recovered))]  # a prefix, in order, nothing garbled
    record_size = 31 + len(serialize_message(messages[0]))  # message record: 31 bytes of fields + data
    assert 0 < len(recovered) < count
    assert (count - len(recovered)) * record_size <= chunk_size + record_size  # lost: at most one chunk
    with pytest.raises(BagCorruptError, match=f"messages can be recovered \\(/joint_states: {len(recovered)}[,)]"):
        list(read_raw(path))


def test_use_sim_time_logs_clock_time_and_waits_for_the_first_clock(ros, launch, tmp_path):
    path = tmp_path / "sim.mcap"
    clock = ros.node.create_publisher(Clock, "/clock", 10)
    chatter = ros.node.create_publisher(String, "/chatter", 100)
    recorder = launch("mcap_recorder", "-o", str(path), "/chatter", "--ros-args", "-p", "use_sim_time:=true",
                      "-p", "discovery_period:=0.1")
    assert not ros.spin_until(lambda: chatter.get_subscription_count() > 0, 4.0), "subscribed before /clock"

    def tick(seconds):
        clock.publish(Clock(clock=Duration(seconds=seconds).to_msg()))

    tick(42)
    assert ros.spin_until(lambda: (tick(42), chatter.get_subscription_count() > 0)[1], 15.0)
    for k in range(10):
        tick(43 + k)
        clock.wait_for_all_acked(ACKED)
        chatter.publish(String(data=str(k)))
    _all_acked({"/chatter": chatter})
    assert recorder.stop(signal.SIGINT) == 0
    assert [m.data for _, m, _ in read_messages(path)] == [str(k) for k in range(10)]
    raw = list(read_raw(path))
    # sim time, not the wall clock: between the first and the last tick (a message is logged when
    # the recorder's executor takes it, by then it may have taken in later ticks)
    assert all(42 * 10**9 <= m.log_time <= 52 * 10**9 for m in raw)
    assert [m.log_time for m in raw] == sorted(m.log_time for m in raw)
    assert all(m.publish_time > 10**18 for m in raw)  # the publisher's wall-clock source timestamp


def test_recording_and_replaying_in_process_from_python(ros, tmp_path):
    path = tmp_path / "in_process.mcap"
    publisher = ros.node.create_publisher(String, "/events", 100)
    recorder = McapRecorder([Parameter("output", value=str(path)), Parameter("topics", value=["/events"])],
                            context=ros.context)
    ros.executor.add_node(recorder)
    _wait_subscribed(ros, {"/events": publisher})
    for k in range(10):
        publisher.publish(String(data=f"event {k}"))
    assert ros.spin_until(lambda: recorder.message_counts.get("/events") == 10, 10.0)
    recorder.drain()
    recorder.close()
    ros.executor.remove_node(recorder)
    recorder.destroy_node()
    assert [m.data for _, m, _ in read_messages(path)] == [f"event {k}" for k in range(10)]

    replayed = []
    ros.node.create_subscription(String, "/replayed", lambda m: replayed.append(m.data), 100)
    player = McapPlayer([Parameter("bag", value=str(path)), Parameter("rate", value=0.0),
                         Parameter("remap", value=["/events:=/replayed"]),
                         Parameter("wait_for_subscribers", value=True)], context=ros.context)
    result = []
    thread = threading.Thread(target=lambda: result.append(player.play(threading.Event())))
    thread.start()
    assert ros.spin_until(lambda: len(replayed) == 10 and not thread.is_alive(), 20.0)
    assert result == [0] and replayed == [f"event {k}" for k in range(10)]
    player.destroy_node()


def test_a_bag_on_sim_time_runs_on_across_the_sims_resets(ros, launch, tmp_path):
    """The demo's recording: the lockstep sim reset twice under a recorder with log_time:=sim. The
    log times are the header stamps, on the sim's clock, and never go back."""
    from std_srvs.srv import Trigger
    from sim_bridge.lockstep import LockstepDriver
    path = tmp_path / "resets.mcap"
    launch("sim_bridge", "--ros-args", "-p", "mode:=lockstep", "-p", "scenario:=demo1")
    recorder = launch("mcap_recorder", "-o", str(path), "/joint_states", "/clock", "--ros-args",
                      "-p", "log_time:=sim", "-p", "discovery_period:=0.1")
    driver = LockstepDriver(ros.node, lambda state: [0.0] * 7, record=True)
    driver.wait_for_sim(ros.executor)
    assert ros.spin_until(lambda: ros.node.count_subscribers("/joint_states") >= 2, 20.0)
    stamps = []
    for reset in range(3):
        if reset:
            before = driver.latest.time
            assert ros.call(Trigger, "/sim_bridge/reset").success
            assert ros.spin_until(lambda: driver.latest.time > before, 10.0)
        driver.run(ros.executor, steps=200)
        stamps.append(driver.latest.time)
    assert recorder.stop(signal.SIGINT) == 0
    messages = list(read_messages(path, ["/joint_states", "/clock"]))  # in log-time order
    ns = lambda stamp: stamp.sec * 10**9 + stamp.nanosec  # noqa: E731
    states = [(log, ns(message.header.stamp)) for topic, message, log in messages if topic == "/joint_states"]
    clocks = {ns(message.clock) for topic, message, _ in messages if topic == "/clock"}
    header = [stamp for _, stamp in states]
    # the sim's stamps run on across both resets as they come (they went back to 0 at each reset before)
    received = [state.time for state in driver.states]
    assert received == sorted(received) and len(set(header)) > 3 * 200 - 10
    assert header[-1] >= round(stamps[-1] * 1e9) > 590 * 10**6  # 3 x 200 steps and two resets, not 0.2 s
    # one clock: each state is logged at its stamp, a time of the sim's clock, as is everything else
    assert all(log == stamp for log, stamp in states)
    assert set(header) <= clocks and {log for _, _, log in messages} <= clocks
    # the derived /tf (stamped at its log time, test_visualization.py) of each tenth state at its time
    tf = [raw.log_time for raw in read_raw(path, ["/tf"])]
    assert len(tf) >= len(header) // 10 - 1 and set(tf) <= set(header)


def test_header_stamps_are_read_from_the_serialized_bytes_of_either_endianness():
    import struct
    from kp_promp.ros.mcap_recorder import header_stamp
    message = JointState()
    message.header.stamp.sec, message.header.stamp.nanosec = 5, 7
    assert header_stamp(serialize_message(message)) == 5_000_000_007  # little endian, as rclpy writes
    assert header_stamp(b"\x00\x00\x00\x00" + struct.pack(">iI", 5, 7) + b"rest") == 5_000_000_007
    assert header_stamp(b"\x00\x01\x00\x00\x05") == 0, "too short: no stamp (logged at receive time)"
