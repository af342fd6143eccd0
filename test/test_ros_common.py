"""kp_promp.ros.common: the arm state of a JointState, by the names of either description."""

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from kp_promp.robot import JOINT_NAMES, FrankaNames
from kp_promp.ros.common import arm_state


def joint_state(names, positions, velocities=None) -> JointState:
    message = JointState(name=list(names), position=[float(p) for p in positions])
    message.velocity = [float(v) for v in (velocities if velocities is not None else [])]
    message.header.stamp.sec, message.header.stamp.nanosec = 3, 500_000_000
    return message


@pytest.mark.parametrize("prefix", ["panda", "fr3"])
def test_arm_state_matches_joints_by_name_in_any_order(prefix):
    names = FrankaNames(prefix).joint_names
    order = [8, 3, 0, 6, 1, 7, 2, 5, 4]
    positions, velocities = np.arange(9) * 0.1, np.arange(9) * -0.01
    state = arm_state(joint_state([names[i] for i in order], positions[order], velocities[order]),
                      FrankaNames(prefix))
    np.testing.assert_array_equal(state.q, positions[:7])
    np.testing.assert_array_equal(state.dq, velocities[:7])
    assert state.finger_width == pytest.approx(0.7 + 0.8) and state.stamp == 3.5


def test_arm_state_follows_a_change_of_the_names_order_and_refuses_a_missing_joint_every_time():
    """The name layout is worked out once per order of names: another order is another layout."""
    positions = np.arange(9) * 0.1
    for order in ([0, 1, 2, 3, 4, 5, 6, 7, 8], [8, 7, 6, 5, 4, 3, 2, 1, 0], [0, 1, 2, 3, 4, 5, 6, 7, 8]):
        state = arm_state(joint_state([JOINT_NAMES[i] for i in order], positions[order]))
        np.testing.assert_array_equal(state.q, positions[:7])
        assert state.finger_width == pytest.approx(1.5)
    for _ in range(2):
        with pytest.raises(ValueError, match=r"missing joints \['panda_joint4'\]"):
            arm_state(joint_state([n for n in JOINT_NAMES if n != "panda_joint4"], np.zeros(8)))


def test_arm_state_refuses_another_prefix_wrong_lengths_and_non_finite_values():
    with pytest.raises(ValueError, match="missing joints"):
        arm_state(joint_state(JOINT_NAMES, np.zeros(9)), FrankaNames("fr3"))
    with pytest.raises(ValueError, match="9 names but 8 positions"):
        arm_state(joint_state(JOINT_NAMES, np.zeros(8)))
    with pytest.raises(ValueError, match="non-finite"):
        arm_state(joint_state(JOINT_NAMES, [np.nan] + [0.0] * 8))
    assert np.isnan(arm_state(joint_state(JOINT_NAMES[:7], np.zeros(7))).finger_width)
