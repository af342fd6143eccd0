"""Drive a ``lockstep`` sim over DDS from Python: one command per new joint state.

A helper for benchmarks, tests and scripted runs (the product controller is a node of its
own). It answers each joint state stamp once, so the republications of a waiting sim
never make it send two commands for one state::

    driver = LockstepDriver(node, lambda state: np.zeros(7))
    driver.wait_for_sim(executor)
    driver.run(executor, steps=1000)
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np
from numpy.typing import NDArray
from rclpy.executors import Executor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

__all__ = ["LockstepDriver", "ObservedState"]

_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)


@dataclass(frozen=True, eq=False)
class ObservedState:
    """A joint state as received: sim ``time`` (s) and arrays (9,)."""

    time: float
    position: NDArray
    velocity: NDArray
    effort: NDArray


class LockstepDriver:
    """Publishes ``policy(state)`` (7 torques) on ``/effort_controller/commands`` per new state.

    Parameters
    ----------
    node : Node
        The caller's node (spun by the caller's executor).
    policy : callable, optional
        Maps an :class:`ObservedState` to 7 torques; ``None`` sends zeros.
    record : bool
        Keep every observed state in :attr:`states`.
    """

    def __init__(self, node: Node, policy: Callable[[ObservedState], Sequence[float]] | None = None,
                 record: bool = False):
        self.policy = policy or (lambda state: np.zeros(7))
        self.record = record
        self.states: list[ObservedState] = []
        self.latest: ObservedState | None = None
        self.answered = 0
        self.active = False
        self._last_stamp: tuple[int, int] | None = None
        self._answered_time: float | None = None
        self._publisher = node.create_publisher(Float64MultiArray, "/effort_controller/commands", _QOS)
        self._subscription = node.create_subscription(JointState, "/joint_states", self._on_state, _QOS)

    def _on_state(self, message: JointState) -> None:
        stamp = (message.header.stamp.sec, message.header.stamp.nanosec)
        if stamp == self._last_stamp:
            return
        self._last_stamp = stamp
        state = ObservedState(stamp[0] + 1e-9 * stamp[1], np.array(message.position), np.array(message.velocity),
                              np.array(message.effort))
        self.latest = state
        if self.record:
            self.states.append(state)
        if self.active:
            self._answer(state)

    def _answer(self, state: ObservedState) -> None:
        self._publisher.publish(Float64MultiArray(data=[float(v) for v in self.policy(state)]))
        self._answered_time = state.time
        self.answered += 1

    def wait_for_sim(self, executor: Executor, timeout: float = 15.0) -> None:
        """Spin until the sim is discovered both ways and a state arrived; ``TimeoutError`` if not."""
        deadline = time.monotonic() + timeout
        while not (self._publisher.get_subscription_count() and self._subscription.get_publisher_count()
                   and self.latest is not None):
            if time.monotonic() > deadline:
                raise TimeoutError(f"no lockstep sim answered within {timeout} s")
            executor.spin_once(timeout_sec=0.01)

    def run(self, executor: Executor, steps: int, timeout: float = 60.0) -> None:
        """Answer ``steps`` more states, starting with the latest one if it is still unanswered."""
        target = self.answered + steps
        self.active = True
        if self.latest is not None and self.latest.time != self._answered_time:
            self._answer(self.latest)  # the sim is waiting on the state we already have
        deadline = time.monotonic() + timeout
        try:
            while self.answered < target:
                if time.monotonic() > deadline:
                    raise TimeoutError(f"lockstep run: {self.answered} of {target} steps after {timeout} s")
                executor.spin_once(timeout_sec=0.05)
        finally:
            self.active = False
