"""mcap_player as a separate process, replaying bags written with BagWriter to the test's node."""

from __future__ import annotations

import signal
import statistics
import time

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from kp_promp.ros.bag import BagWriter, read_raw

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


class Inbox:
    """Messages received on one subscription, with their monotonic arrival times."""

    def __init__(self, ros, msg_type, topic, qos=KEEP_ALL):
        self.items: list = []
        self.arrivals: list[float] = []
        ros.node.create_subscription(msg_type, topic, self._take, qos)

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
    assert abs(statistics.median(gaps) - 0.050) < 0.010  # 100 ms of bag time at rate 2
    assert abs(ticks.arrivals[-1] - ticks.arrivals[0] - 0.500) < 0.060
    times = [m.clock.sec * 10**9 + m.clock.nanosec for m in clock.items]
    assert len(times) >= 30 and all(T0 <= t <= T0 + 1000 * MS for t in times)
    steps = [b - a for a, b in zip(times, times[1:])]
    assert all(step > 0 and step % (20 * MS) == 0 for step in steps)  # every 20 ms of bag time
    slope = (times[-1] - times[0]) / 1e9 / (clock.arrivals[-1] - clock.arrivals[0])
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
    assert ros.spin_until(lambda: len(states.items) == count, 30.0), f"{len(states.items)} of {count} received"
    assert _finish(ros, player) == 0
    assert [m.position[0] for m in states.items] == [float(i) for i in range(count)]
    assert states.arrivals[-1] - states.arrivals[0] < 10.0  # well under the 30 s recorded
    assert clock.items and clock.items[-1].clock.sec * 10**9 + clock.items[-1].clock.nanosec == T0 + 29_900 * MS


def test_start_offset_and_loop_until_stopped(ros, launch, tmp_path):
    ticks = Inbox(ros, String, "/tick")
    player = launch("mcap_player", str(_ticks_bag(tmp_path / "ticks.mcap")), "--rate", "0", "--start-offset",
                    "0.5", "--loop", "--topics", "/tick", "--wait-for-subscribers")
    assert ros.spin_until(lambda: len(ticks.items) >= 12, 20.0)
    assert player.alive()
    assert player.stop(signal.SIGINT) == 0
    assert [m.data for m in ticks.items[:12]] == [str(k) for k in range(5, 11)] * 2


def test_damaged_or_missing_bags_are_reported_without_a_traceback(ros, launch, tmp_path):
    intact = tmp_path / "intact.mcap"
    with BagWriter(intact, chunk_size=4096) as bag:
        for i in range(500):
            bag.write("/joint_states", JointState(name=["j"], position=[float(i)]), T0 + i * MS)
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(intact.read_bytes()[: intact.stat().st_size * 2 // 3])
    recoverable = sum(1 for _ in read_raw(truncated, strict=False, logger=None))
    assert 0 < recoverable < 500
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not a bag at all" * 64)
    damaged = ["DAMAGED", "truncated", f"recoverable: {recoverable} messages"]
    cases = [
        ((str(truncated), "--rate", "0", "--strict"), 1, [*damaged, "not playing a damaged bag"]),
        ((str(truncated), "--rate", "0"), 0, [*damaged, "playing what", f"Published {recoverable} messages"]),
        ((str(junk),), 1, ["not an MCAP file"]),
        ((str(tmp_path / "missing.mcap"),), 1, ["no bag at"]),
    ]
    for args, code, phrases in cases:
        player = launch("mcap_player", *args)
        assert _finish(ros, player) == code, args
        log = player.log_path.read_text()
        assert "Traceback" not in log and all(phrase in log for phrase in phrases), log
