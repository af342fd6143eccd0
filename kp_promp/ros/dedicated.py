"""Subscriptions served by a thread of their own, outside the node's executor: the 1 kHz path.

rclpy's executor (7.1.6) rebuilds its wait set from every entity of every node in Python
on each wake, then wraps the callback in a task: with the dozen entities of a node
(parameter services, its own services, timers, subscriptions) that is about 0.15 ms per
message here (``benchmarks/bench_realtime.py``), more than the rest of a hop. A
:class:`DedicatedSubscriptions` waits on its subscriptions alone (and a guard condition
that wakes it to stop), takes each message and calls the callback on its thread: some
15 us per message. rclpy's ``EventsExecutor`` would do the same for every entity, but
the one in 7.1.6 supports no guard conditions (the controller's signal handling) and did
not end on SIGINT when tried here.

Order. The topics have priorities in the order given (:class:`Topic`): before each message the
thread takes, it takes every pending message of the topics before that one. kp_controller lists
the object poses before the joint states, so a pose that arrived before a joint state is fused
before that state's cycle, as a single-threaded node takes them in order, and a replayed stream
gives the same commands however the threads are scheduled.

The subscriptions are created through rcl like any other of the node (the topic names are
resolved against the node's namespace and remapped as usual, and the graph shows them under
the node), but the node's executor does not know them. Their callbacks therefore run
concurrently with the executor's callbacks: a node that is not thread-safe anyway passes
the ``lock`` it also holds in its other callbacks (:func:`serialized`). An exception in
a callback is logged (throttled) and the thread goes on: a bad message never silences
the node.
"""

from __future__ import annotations

import contextlib
import functools
import threading
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.type_support import check_for_type_support

__all__ = ["DedicatedSubscriptions", "Topic", "serialized"]

_WAKE_NS = 100_000_000  # the thread also looks at the context's state this often (a shutdown elsewhere)


def serialized(lock: threading.Lock | threading.RLock, callback: Callable[..., Any]) -> Callable[..., Any]:
    """``callback`` run while holding ``lock`` (for the executor's callbacks of a node with a dedicated one)."""
    @functools.wraps(callback)
    def call(*args: Any) -> Any:
        with lock:
            return callback(*args)
    return call


@dataclass(frozen=True)
class Topic:
    """A subscription of a :class:`DedicatedSubscriptions`: as for ``Node.create_subscription``."""

    msg_type: type
    name: str
    callback: Callable[[Any], None]
    qos: QoSProfile


class DedicatedSubscriptions:
    """``topic.callback(message)`` for every message of each of ``topics``, on one thread of their own.

    Parameters
    ----------
    node : the node that owns the subscriptions (name resolution, graph, logger).
    topics : the subscriptions, by priority: a pending message of an earlier one is always taken first.
    lock : the lock the node's other callbacks hold (every callback here holds it), or None when the
        callbacks are thread-safe.
    """

    def __init__(self, node: Node, topics: Sequence[Topic], lock: threading.Lock | threading.RLock | None = None):
        if not topics:
            raise ValueError("topics: name at least one")
        self._node = node
        self._subscriptions = []
        for topic in topics:
            check_for_type_support(topic.msg_type)
            qos = topic.qos.get_c_qos_profile()
            with node.handle:
                subscription = _rclpy.Subscription(node.handle, topic.msg_type, topic.name, qos)
            callback = topic.callback if lock is None else serialized(lock, topic.callback)
            self._subscriptions.append((subscription, topic.msg_type, callback, subscription.get_topic_name()))
        #: the resolved names of the topics, in their order
        self.topic_names: tuple[str, ...] = tuple(name for *_, name in self._subscriptions)
        self._wake = _rclpy.GuardCondition(node.context.handle)
        self._stopping = threading.Event()
        self.errors = 0  # callbacks that raised (logged, the thread went on)
        # not a daemon: the interpreter waits for it at exit rather than unloading the middleware under it (a
        # daemon thread inside rcl_wait at exit ends the process in std::terminate); it ends on destroy() or
        # within _WAKE_NS of the context's shutdown (rclpy's signal handler, run_node), woken at once here
        self._thread = threading.Thread(target=self._run, name=f"dedicated:{self.topic_names[-1]}")
        self._thread.start()
        node.context.on_shutdown(self._wake_up)

    def get_publisher_count(self, index: int = 0) -> int:
        """Publishers matched by the subscription to ``topics[index]``."""
        return self._subscriptions[index][0].get_publisher_count()

    def destroy(self, timeout: float = 2.0) -> None:
        """Stop the thread and destroy the subscriptions (idempotent)."""
        if self._stopping.is_set():
            return
        self._stopping.set()
        self._wake_up()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout)
        for subscription, *_ in self._subscriptions:
            subscription.destroy_when_not_in_use()
        self._wake.destroy_when_not_in_use()

    def _wake_up(self) -> None:
        try:
            self._wake.trigger_guard_condition()
        except Exception:  # noqa: BLE001 - destroyed, or the context is shut down: the thread sees it within _WAKE_NS
            pass

    def _run(self) -> None:
        context = self._node.context
        wait_set = _rclpy.WaitSet(len(self._subscriptions), 1, 0, 0, 0, 0, context.handle)
        while not self._stopping.is_set() and context.ok():
            try:
                with contextlib.ExitStack() as in_use:  # none is destroyed while in use here
                    for subscription, *_ in self._subscriptions:
                        in_use.enter_context(subscription)
                    in_use.enter_context(self._wake)
                    wait_set.clear_entities()
                    for subscription, *_ in self._subscriptions:
                        wait_set.add_subscription(subscription)
                    wait_set.add_guard_condition(self._wake)
                    wait_set.wait(_WAKE_NS)  # releases the interpreter lock while it waits
                    while self._take_first_pending():
                        pass
            except Exception as error:  # noqa: BLE001 - rcl errors once the context is shut down
                if self._stopping.is_set() or not context.ok():
                    return
                self._node.get_logger().error(f"{self.topic_names}: {error!r}", throttle_duration_sec=1.0)

    def _take_first_pending(self) -> bool:
        """Take and handle the next message of the first topic that has one; False when none has."""
        for subscription, msg_type, callback, name in self._subscriptions:
            if self._stopping.is_set():
                return False
            taken = subscription.take_message(msg_type, False)
            if taken is None:
                continue
            try:
                callback(taken[0])
            except Exception as error:  # noqa: BLE001 - never let one message end the 1 kHz path
                self.errors += 1
                self._node.get_logger().error(f"{name}: callback failed: {error!r}", throttle_duration_sec=1.0)
            return True
        return False
