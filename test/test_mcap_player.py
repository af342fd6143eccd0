"""mcap_player as a separate process, replaying bags written with BagWriter to the test's node."""

from __future__ import annotations

import signal
import statistics
import time
from pathlib import Path

import pytest
import yaml
from mcap.writer import CompressionType, Writer
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from kp_promp.ros.bag import BagWriter, message_definition, qos_profiles_yaml, read_raw
from kp_promp.ros.mcap_player import McapPlayer

T0 = 1_750_000_000 * 10**9
MS = 10**6
LATCHED = QoSProfile(depth=1, durability=DurabilityPolicy.TRANSIENT_LOCAL)
KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1)


def _ticks_bag(path):
    """/latched (offered transient local) at T0, /tick 0..10 every 100 ms, /other every 200 ms."""
    with BagWriter(path) as bag:
        bag.add_topic("/latched", "std_msgs/msg/String", [LATCHED])
        bag.write("/latched", String(data="model v1"), T0)
        for k in range(11):
            bag.write("/tick", String(data=str(k)), T0 + k * 100 * MS)
            if k % 2 == 0:
                bag.write("/other", Float64MultiArray(data=[float(k)]), T0 + k * 100 * MS + 1)
    return path


def _crafted_bag(path, channels):
    """A bag another tool (or damage) could give: ``channels`` maps topic -> offered_qos_profiles text.

    Each channel gets 5 std_msgs/String messages, 10 ms apart; BagWriter refuses to write such bags.
    """
    with open(path, "wb") as stream:
        writer = Writer(stream, compression=CompressionType.NONE)
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema("std_msgs/msg/String", "ros2msg",
                                        message_definition("std_msgs/msg/String").text.encode())
        for topic, qos in channels.items():
            channel = writer.register_channel(topic, "cdr", schema, metadata={"offered_qos_profiles": qos})
            for i in range(5):
                writer.add_message(channel, T0 + i * 10 * MS, serialize_message(String(data=str(i))),
                                   T0 + i * 10 * MS, i)
        writer.finish()
    return path


def _bag_directory(path, metadata_text):
    """A rosbag2 bag directory as BagWriter writes it, with its metadata.yaml replaced by ``metadata_text``."""
    with BagWriter(path) as bag:
        bag.write("/chatter", String(data="hello"), T0)
    (path / "metadata.yaml").write_text(metadata_text)
    return path


class Inbox:
    """Messages received on one subscription, with their monotonic arrival times."""

    def __init__(self, ros, msg_type, topic, qos=KEEP_ALL):
        self.items: list = []
        self.arrivals: list[float] = []
        self.subscription = ros.node.create_subscription(msg_type, topic, self._take, qos)

    def _take(self, message):
        self.items.append(message)
        self.arrivals.append(time.monotonic())


def _finish(ros, player, timeout=20.0) -> int:
    assert ros.spin_until(lambda: not player.alive(), timeout), "the player did not exit"
    return player.popen.returncode


def test_recorded_timing_scaled_by_rate_with_clock(ros, launch, tmp_path):
    ticks = Inbox(ros, String, "/tick")
    clock = Inbox(ros, Clock, "/clock", QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))
    player = launch("mcap_player", str(_ticks_bag(tmp_path / "ticks.mcap")), "--rate", "2", "--topics", "/tick",
                    "--clock-frequency", "50", "--wait-for-subscribers")
    assert ros.spin_until(lambda: len(ticks.items) == 11, 20.0)
    assert _finish(ros, player) == 0
    assert [m.data for m in ticks.items] == [str(k) for k in range(11)]
    gaps = [b - a for a, b in zip(ticks.arrivals, ticks.arrivals[1:])]
    # 100 ms of bag time at rate 2; medians, because a loaded machine delays single arrivals
    assert abs(statistics.median(gaps) - 0.050) < 0.010
    times = [m.clock.sec * 10**9 + m.clock.nanosec for m in clock.items]
    assert len(times) >= 30 and all(T0 <= t <= T0 + 1000 * MS for t in times)
    steps = [b - a for a, b in zip(times, times[1:])]
    assert all(step > 0 and step % (20 * MS) == 0 for step in steps)  # every 20 ms of bag time
    wall_gaps = [b - a for a, b in zip(clock.arrivals, clock.arrivals[1:])]
    slope = statistics.median(steps) / 1e9 / statistics.median(wall_gaps)
    assert abs(slope - 2.0) < 0.3  # bag seconds per wall second


def test_remapping_selection_and_latched_topic_for_a_late_subscriber(ros, launch, tmp_path):
    renamed = Inbox(ros, String, "/renamed")
    original = Inbox(ros, String, "/tick")
    other = Inbox(ros, Float64MultiArray, "/other")
    early = Inbox(ros, String, "/latched", LATCHED)
    player = launch("mcap_player", str(_ticks_bag(tmp_path / "ticks.mcap")), "--topics", "/tick", "/latched",
                    "--wait-for-subscribers", "--ros-args", "-p", "remap:=['/tick:=/renamed']")
    assert ros.spin_until(lambda: len(renamed.items) >= 3, 20.0)
    late = Inbox(ros, String, "/latched", LATCHED)  # joins 200+ ms after /latched was published
    assert ros.spin_until(lambda: late.items and len(renamed.items) == 11, 10.0)
    assert _finish(ros, player) == 0
    assert [m.data for m in renamed.items] == [str(k) for k in range(11)]
    assert [m.data for m in late.items] == ["model v1"] == [m.data for m in early.items]
    assert original.items == [] and other.items == []


def test_as_fast_as_acknowledged_loses_nothing(ros, launch, tmp_path):
    path, count = tmp_path / "states.mcap", 3000
    with BagWriter(path) as bag:  # 30 s of 100 Hz joint states
        for i in range(count):
            bag.write("/joint_states", JointState(name=["j"], position=[float(i)]), T0 + i * 10 * MS)
    states = Inbox(ros, JointState, "/joint_states")
    clock = Inbox(ros, Clock, "/clock", QoSProfile(depth=10))
    player = launch("mcap_player", str(path), "--rate", "0", "--clock-frequency", "10", "--wait-for-subscribers")
    # 120 s: a hang guard; paced playback could not be faster than the 30 s recorded
    assert ros.spin_until(lambda: len(states.items) == count, 120.0), f"{len(states.items)} of {count} received"
    assert _finish(ros, player) == 0
    assert [m.position[0] for m in states.items] == [float(i) for i in range(count)]
    # not paced: faster than the recorded span (about 1 s idle; 11 s seen at load 10, so no tighter bound)
    assert states.arrivals[-1] - states.arrivals[0] < 0.9 * (count - 1) * 10 * MS / 1e9
    assert clock.items and clock.items[-1].clock.sec * 10**9 + clock.items[-1].clock.nanosec == T0 + 29_900 * MS


def test_start_offset_and_loop_until_stopped(ros, launch, tmp_path):
    ticks = Inbox(ros, String, "/tick")
    player = launch("mcap_player", str(_ticks_bag(tmp_path / "ticks.mcap")), "--rate", "0", "--start-offset",
                    "0.5", "--loop", "--topics", "/tick", "--wait-for-subscribers")
    assert ros.spin_until(lambda: len(ticks.items) >= 12, 20.0)
    assert player.alive()
    assert player.stop(signal.SIGINT) == 0
    assert [m.data for m in ticks.items[:12]] == [str(k) for k in range(5, 11)] * 2


def _truncated_bag(tmp_path) -> tuple[Path, int]:
    """A bag cut at 2/3 of its length, and the number of messages recoverable from it."""
    intact = tmp_path / "intact.mcap"
    with BagWriter(intact, chunk_size=4096) as bag:
        for i in range(500):
            bag.write("/joint_states", JointState(name=["j"], position=[float(i)]), T0 + i * MS)
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(intact.read_bytes()[: intact.stat().st_size * 2 // 3])
    recoverable = sum(1 for _ in read_raw(truncated, strict=False, logger=None))
    assert 0 < recoverable < 500
    return truncated, recoverable


def _truncated_strict(tmp_path):
    truncated, recoverable = _truncated_bag(tmp_path)
    return ((truncated, "--rate", "0", "--strict"), 1,
            ["DAMAGED", "truncated", f"recoverable: {recoverable} messages", "not playing a damaged bag"])


def _truncated_recovered(tmp_path):
    truncated, recoverable = _truncated_bag(tmp_path)
    return ((truncated, "--rate", "0"), 0, ["DAMAGED", "truncated", f"recoverable: {recoverable} messages",
                                            "playing what", f"Published {recoverable} messages"])


def _junk(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a bag at all" * 64)
    return (junk,), 1, ["not an MCAP file"]


def _missing(tmp_path):
    return (tmp_path / "missing.mcap",), 1, ["no bag at"]


def _unparsable_qos(tmp_path):
    bag = _crafted_bag(tmp_path / "qos.mcap", {"/chatter": "- history: [unclosed"})
    return ((bag,), 1, ["Not playing /chatter: offered_qos_profiles is not valid YAML", "(line 1, column 21)",
                        "Nothing to play"])


def _qos_entry_not_a_profile(tmp_path):
    bag = _crafted_bag(tmp_path / "qos.mcap", {"/chatter": "- just text"})
    return (bag,), 1, ["Not playing /chatter: offered_qos_profiles[0] is not a QoS profile", "Nothing to play"]


def _invalid_topic_name(tmp_path):
    bag = _crafted_bag(tmp_path / "topic.mcap", {"/has space/!!": qos_profiles_yaml([QoSProfile(depth=10)])})
    return (bag,), 1, ["Not playing '/has space/!!'", "Invalid topic name", "Nothing to play"]


def _invalid_topic_name_besides_a_valid_one(tmp_path):
    qos = qos_profiles_yaml([QoSProfile(depth=10)])
    bag = _crafted_bag(tmp_path / "topics.mcap", {"/has space/!!": qos, "/chatter": qos})
    return (bag, "--rate", "0"), 0, ["Not playing '/has space/!!'", "Published 5 messages"]


def _unparsable_metadata(tmp_path):
    bag = _bag_directory(tmp_path / "bag", "rosbag2_bagfile_information: [1, 2\n")
    return (bag,), 1, ["metadata.yaml is not valid YAML: expected ',' or ']'"]


def _metadata_a_list(tmp_path):
    bag = _bag_directory(tmp_path / "bag", "- 1\n- 2\n")
    return (bag,), 1, ["metadata.yaml is not a rosbag2 metadata file: a YAML list, not a mapping"]


def _metadata_file_paths_not_a_list(tmp_path):
    bag = _bag_directory(tmp_path / "bag", "rosbag2_bagfile_information:\n  relative_file_paths: 7\n")
    return (bag,), 1, ["metadata.yaml: relative_file_paths is not a list of file names"]


@pytest.mark.parametrize("case", [
    _truncated_strict, _truncated_recovered, _junk, _missing, _unparsable_qos, _qos_entry_not_a_profile,
    _invalid_topic_name, _invalid_topic_name_besides_a_valid_one, _unparsable_metadata, _metadata_a_list,
    _metadata_file_paths_not_a_list], ids=lambda case: case.__name__.lstrip("_"))
def test_damaged_or_missing_bags_are_reported_without_a_traceback(ros, launch, tmp_path, case):
    args, code, phrases = case(tmp_path)
    player = launch("mcap_player", *map(str, args))
    assert _finish(ros, player) == code, args
    log = player.log_path.read_text()
    assert "Traceback" not in log and all(phrase in log for phrase in phrases), log
    if code == 1:
        assert len([line for line in log.splitlines() if line.startswith("[ERROR]")]) == 1, log


@pytest.mark.parametrize("rate, gap", [("0", 10**15), ("1", 10**15), ("0", 10**18)],
                         ids=["rate0", "rate1", "rate0-beyond-clock-range"])
def test_a_huge_gap_in_log_time_is_skipped_not_played(ros, launch, tmp_path, rate, gap):
    """Log times T0, T0 + 10 ms, then ``gap`` later (11.6 days; 31.7 years, past /clock's int32 seconds)."""
    far = T0 + 10 * MS + gap
    times = [T0, T0 + 10 * MS, far, far + 10 * MS]
    path = tmp_path / "outlier.mcap"
    with BagWriter(path) as bag:
        for i, log_time in enumerate(times):
            bag.write("/chatter", String(data=str(i)), log_time)
    clock = Inbox(ros, Clock, "/clock", QoSProfile(depth=1000))
    player = launch("mcap_player", str(path), "--rate", rate, "--wait-for-subscribers")
    # the player waits for /chatter's subscriber: subscribe once its /clock has matched ours, so that no
    # tick goes out before (a volatile /clock published before the match is lost)
    assert ros.spin_until(lambda: clock.subscription.get_publisher_count() > 0, 60.0), player.output()
    chatter = Inbox(ros, String, "/chatter")
    assert ros.spin_until(lambda: len(chatter.items) == 4, 60.0), f"{len(chatter.items)} of 4 received"
    assert _finish(ros, player, timeout=60.0) == 0
    assert [m.data for m in chatter.items] == ["0", "1", "2", "3"]
    assert chatter.arrivals[-1] - chatter.arrivals[0] < 5.0
    log = player.log_path.read_text()
    assert log.count("over max_gap (10 s)") == 1 and "Published 4 messages" in log, log
    ticks = [m.clock.sec * 10**9 + m.clock.nanosec for m in clock.items]
    if far < 2**31 * 10**9:
        assert ticks and set(ticks) <= set(times) and ticks[-1] == far + 10 * MS  # /clock jumps over the gap
    else:
        assert set(ticks) <= {T0, T0 + 10 * MS} and log.count("does not fit in /clock") == 1, log


def test_config_yaml_holds_the_code_defaults(ros):
    document = yaml.safe_load((Path(__file__).resolve().parents[1] / "config" / "mcap_player.yaml").read_text())
    player = McapPlayer(context=ros.context)
    try:
        defaults = {name: player.get_parameter(name).value for name in document["mcap_player"]["ros__parameters"]}
        declared = {name for name, parameter in player._parameters.items()
                    if parameter.type_ != Parameter.Type.NOT_SET} - {"use_sim_time", "start_type_description_service"}
    finally:
        player.destroy_node()
    assert document["mcap_player"]["ros__parameters"] == defaults
    assert declared == set(defaults)
