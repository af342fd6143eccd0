"""A subscription served by a thread of its own, outside the node's executor: the 1 kHz path.

rclpy's executor (7.1.6) rebuilds its wait set from every entity of every node in Python
on each wake, then wraps the callback in a task: with the dozen entities of a node
(parameter services, its own services, timers, subscriptions) that is about 0.15 ms per
message here (``benchmarks/bench_realtime.py``), more than the rest of a hop. A
:class:`DedicatedSubscription` waits on one subscription alone (and a guard condition
that wakes it to stop), takes each message and calls the callback on its thread: some
15 us per message. rclpy's ``EventsExecutor`` would do the same for every entity, but
the one in 7.1.6 supports no guard conditions (the controller's signal handling) and did
not end on SIGINT when tried here.

The subscription is created through rcl like any other of the node (the topic name is
resolved against the node's namespace and remapped as usual, and the graph shows it under
the node), but the node's executor does not know it. Its callback therefore runs
concurrently with the executor's callbacks: a node that is not thread-safe anyway passes
the ``lock`` it also holds in its other callbacks (:func:`serialized`). An exception in
the callback is logged (throttled) and the thread goes on: a bad message never silences
the node.
"""

from __future__ import annotations

import functools
import threading
from typing import Any, Callable

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.type_support import check_for_type_support

__all__ = ["DedicatedSubscription", "serialized"]

_WAKE_NS = 100_000_000  # the thread also looks at the context's state this often (a shutdown elsewhere)


def serialized(lock: threading.Lock | threading.RLock, callback: Callable[..., Any]) -> Callable[..., Any]:
    """``callback`` run while holding ``lock`` (for the executor's callbacks of a node with a dedicated one)."""
    @functools.wraps(callback)
    def call(*args: Any) -> Any:
        with lock:
            return callback(*args)
    return call


class DedicatedSubscription:
    """``callback(message)`` for every message on ``topic``, on a thread of its own.

    Parameters
    ----------
    node : the node that owns the subscription (name resolution, graph, logger).
    msg_type, topic, qos : as for ``Node.create_subscription``.
    callback : called with each message, holding ``lock`` when one is given.
    lock : the lock the node's other callbacks hold, or None when ``callback`` is thread-safe.
    """

    def __init__(self, node: Node, msg_type: type, topic: str, callback: Callable[[Any], None], qos: QoSProfile,
                 lock: threading.Lock | threading.RLock | None = None):
        check_for_type_support(msg_type)
        self._node, self._msg_type = node, msg_type
        self._callback = callback if lock is None else serialized(lock, callback)
        with node.handle:
            self._subscription = _rclpy.Subscription(node.handle, msg_type, topic, qos.get_c_qos_profile())
        self.topic_name: str = self._subscription.get_topic_name()
        self._wake = _rclpy.GuardCondition(node.context.handle)
        self._stopping = threading.Event()
        self.errors = 0  # callbacks that raised (logged, the thread went on)
        # not a daemon: the interpreter waits for it at exit rather than unloading the middleware under it (a
        # daemon thread inside rcl_wait at exit ends the process in std::terminate); it ends on destroy() or
        # within _WAKE_NS of the context's shutdown (rclpy's signal handler, run_node), woken at once here
        self._thread = threading.Thread(target=self._run, name=f"dedicated:{self.topic_name}")
        self._thread.start()
        node.context.on_shutdown(self._wake_up)

    def get_publisher_count(self) -> int:
        return self._subscription.get_publisher_count()

    def destroy(self, timeout: float = 2.0) -> None:
        """Stop the thread and destroy the subscription (idempotent)."""
        if self._stopping.is_set():
            return
        self._stopping.set()
        self._wake_up()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout)
        self._subscription.destroy_when_not_in_use()
        self._wake.destroy_when_not_in_use()

    def _wake_up(self) -> None:
        try:
            self._wake.trigger_guard_condition()
        except Exception:  # noqa: BLE001 - destroyed, or the context is shut down: the thread sees it within _WAKE_NS
            pass

    def _run(self) -> None:
        context = self._node.context
        wait_set = _rclpy.WaitSet(1, 1, 0, 0, 0, 0, context.handle)
        while not self._stopping.is_set() and context.ok():
            try:
                with self._subscription, self._wake:  # neither is destroyed while in use here
                    wait_set.clear_entities()
                    wait_set.add_subscription(self._subscription)
                    wait_set.add_guard_condition(self._wake)
                    wait_set.wait(_WAKE_NS)  # releases the interpreter lock while it waits
                    self._take_all()
            except Exception as error:  # noqa: BLE001 - rcl errors once the context is shut down
                if self._stopping.is_set() or not context.ok():
                    return
                self._node.get_logger().error(f"{self.topic_name}: {error!r}", throttle_duration_sec=1.0)

    def _take_all(self) -> None:
        while not self._stopping.is_set():
            taken = self._subscription.take_message(self._msg_type, False)
            if taken is None:
                return
            try:
                self._callback(taken[0])
            except Exception as error:  # noqa: BLE001 - never let one message end the 1 kHz path
                self.errors += 1
                self._node.get_logger().error(f"{self.topic_name}: callback failed: {error!r}",
                                              throttle_duration_sec=1.0)
