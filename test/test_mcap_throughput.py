"""The recorder takes the robot's streams whole: nothing lost, nothing duplicated or reordered.

Joint states (9 joints) and effort commands (7) at up to 1 kHz, plus a drill pose every 33rd
state (30 Hz at 1 kHz), 15,000 of each (about 30 chunks of zstd turnover), published over DDS by
the test process, reliable, and recorded by mcap_recorder in another process with its defaults.
The publisher waits at least a millisecond between states, so a loaded machine (another test
worker) slows the stream instead of turning it into bursts. Its writers keep all samples until the
recorder has them: with the nodes' keep last 10, a recorder process starved of the CPU for 10 ms by
another test worker loses samples in transport (the writer overwrote them before the repair; the
recorder counts and warns them), which says nothing about the recorder. What the recorder itself
must do under load, its queue (keep all by default) holds: with keep last 1000 this test lost 4 %
of the stream silently under the suite's load. So nothing here depends on the machine's speed or
load. How fast the recorder is against keep-last-10 writers, over a minute at exactly 1 kHz, is
measured by ``benchmarks/bench_recorder.py``.
"""

from __future__ import annotations

import signal
import time

import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.duration import Duration
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from kp_promp.ros.bag import bag_summary, read_messages
from kp_promp.ros.visualization import derived_topics
from test_mcap_support import sample_messages

STATES = 15_000
POSE_EVERY = 33  # states: 30 Hz at 1 kHz
PERIOD = 0.001  # s: the least time between two states


@pytest.mark.timeout(240)
def test_no_message_lost_at_up_to_1khz_states_and_commands_plus_poses(ros, launch, tmp_path):
    path = tmp_path / "run.mcap"
    topics = {"/joint_states": JointState, "/effort_controller/commands": Float64MultiArray,
              "/drill/pose": PoseStamped}
    keep_all = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)
    publishers = {topic: ros.node.create_publisher(msg_type, topic, keep_all) for topic, msg_type in topics.items()}
    recorder = launch("mcap_recorder", "-o", str(path), *topics)
    assert ros.spin_until(lambda: all(p.get_subscription_count() for p in publishers.values()), 20.0)

    template = sample_messages(0)
    state, command, pose = template["/joint_states"], template["/effort_controller/commands"], template["/drill/pose"]
    published = dict.fromkeys(topics, 0)
    start = time.monotonic()
    for i in range(STATES):
        time.sleep(PERIOD)  # pacing the stream (a rate, not a wait for anything)
        state.position[0] = float(i)
        command.data[0] = float(i)
        publishers["/joint_states"].publish(state)
        publishers["/effort_controller/commands"].publish(command)
        if i % POSE_EVERY == 0:
            pose.pose.position.x = float(i // POSE_EVERY)
            publishers["/drill/pose"].publish(pose)
            published["/drill/pose"] += 1
    published["/joint_states"] = published["/effort_controller/commands"] = STATES
    elapsed = time.monotonic() - start
    assert all(p.wait_for_all_acked(Duration(seconds=10)) for p in publishers.values())
    assert recorder.stop(signal.SIGINT) == 0

    log = recorder.log_path.read_text()
    assert "lost in transport" not in log and "Traceback" not in log
    summary = bag_summary(path)
    counts = summary.counts()  # the recorded topics, and the channels derived from them (visualization.py)
    assert summary.complete and {topic: counts[topic] for topic in published} == published
    assert set(counts) - set(published) <= set(derived_topics().values())
    for topic, field in (("/joint_states", lambda m: m.position[0]),
                         ("/effort_controller/commands", lambda m: m.data[0]),
                         ("/drill/pose", lambda m: m.pose.position.x)):
        assert [field(m) for _, m, _ in read_messages(path, [topic])] == [float(k) for k in range(published[topic])]
    print(f"published {sum(published.values())} messages in {elapsed:.1f} s, "
          f"bag {path.stat().st_size / 1e6:.1f} MB")
