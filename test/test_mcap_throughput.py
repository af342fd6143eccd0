"""The recorder keeps up with the robot's rates for a minute: nothing lost, nothing duplicated or reordered.

1 kHz joint states (9 joints) + 1 kHz effort commands (7) + 30 Hz drill poses for 60 s, published over
DDS by the test process with ROS default QoS (reliable, keep last 10) as the nodes do, recorded by
mcap_recorder in another process with its defaults (zstd chunks). The only long test of the suite:
the requirement is a 60 s recording, and shorter runs would not exercise chunk turnover under load
for as long.
"""

from __future__ import annotations

import signal
import time

import pytest
from geometry_msgs.msg import PoseStamped
from rclpy.duration import Duration
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from kp_promp.ros.bag import bag_summary, read_messages
from test_mcap_support import sample_messages

SECONDS = 60
POSE_EVERY = 33  # ms: 30 Hz


@pytest.mark.timeout(240)
def test_no_message_lost_at_1khz_states_and_commands_plus_30hz_pose_for_60_s(ros, launch, tmp_path):
    path = tmp_path / "run.mcap"
    topics = {"/joint_states": JointState, "/effort_controller/commands": Float64MultiArray,
              "/drill/pose": PoseStamped}
    publishers = {topic: ros.node.create_publisher(msg_type, topic, 10) for topic, msg_type in topics.items()}
    recorder = launch("mcap_recorder", "-o", str(path), *topics)
    assert ros.spin_until(lambda: all(p.get_subscription_count() for p in publishers.values()), 20.0)

    template = sample_messages(0)
    state, command, pose = template["/joint_states"], template["/effort_controller/commands"], template["/drill/pose"]
    published = dict.fromkeys(topics, 0)
    late = 0
    start = time.monotonic()
    for i in range(SECONDS * 1000):
        delay = start + i / 1000 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        else:
            late += 1
        state.position[0] = float(i)
        command.data[0] = float(i)
        publishers["/joint_states"].publish(state)
        publishers["/effort_controller/commands"].publish(command)
        if i % POSE_EVERY == 0:
            pose.pose.position.x = float(i // POSE_EVERY)
            publishers["/drill/pose"].publish(pose)
            published["/drill/pose"] += 1
    published["/joint_states"] = published["/effort_controller/commands"] = SECONDS * 1000
    elapsed = time.monotonic() - start
    assert elapsed < SECONDS * 1.1, f"the publishers fell behind: {elapsed:.1f} s"
    assert all(p.wait_for_all_acked(Duration(seconds=10)) for p in publishers.values())
    assert recorder.stop(signal.SIGINT) == 0

    log = recorder.log_path.read_text()
    assert "lost in transport" not in log and "Traceback" not in log
    summary = bag_summary(path)
    assert summary.complete and summary.counts() == published
    for topic, field in (("/joint_states", lambda m: m.position[0]),
                         ("/effort_controller/commands", lambda m: m.data[0]),
                         ("/drill/pose", lambda m: m.pose.position.x)):
        assert [field(m) for _, m, _ in read_messages(path, [topic])] == [float(k) for k in range(published[topic])]
    print(f"published {sum(published.values())} messages in {elapsed:.1f} s ({late} ticks late), "
          f"bag {path.stat().st_size / 1e6:.1f} MB")
