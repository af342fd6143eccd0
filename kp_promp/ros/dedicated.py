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

A recorder of many topics, for which order and latency do not matter, asks for ``ordered=False``
(the ready topics take turns) and a ``gather`` time, takes the CDR bytes (``raw``) with the
middleware's timestamps (``with_info``), adds topics as they are discovered (:meth:`add`), polls the
messages lost in transport (:meth:`lost_messages`) and, at its stop, handles what was received
before it (:meth:`drain`).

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
import time
from dataclasses import dataclass
from typing import Any, Callable, Sequence

from rclpy.event_handler import QoSSubscriptionEventType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.type_support import check_for_type_support

from kp_promp.runtime import check_realtime_priority, realtime_scheduling

__all__ = ["DedicatedSubscriptions", "Topic", "serialized"]

_WAKE_NS = 100_000_000  # the thread also looks at the context's state this often (a shutdown elsewhere)
_TURNS = 16  # rounds of turns (ordered=False) between two waits: a wait with topics ready returns at once


def serialized(lock: threading.Lock | threading.RLock, callback: Callable[..., Any]) -> Callable[..., Any]:
    """``callback`` run while holding ``lock`` (for the executor's callbacks of a node with a dedicated one)."""
    @functools.wraps(callback)
    def call(*args: Any) -> Any:
        with lock:
            return callback(*args)
    return call


@dataclass(frozen=True)
class Topic:
    """A subscription of a :class:`DedicatedSubscriptions`: as for ``Node.create_subscription``.

    ``raw``: the callback gets the serialized CDR bytes (a recorder writes them unchanged).
    ``with_info``: it gets ``(message, info)``, ``info`` the middleware's dict (``source_timestamp``,
    ``received_timestamp``, ... in ns). ``count_lost``: :meth:`DedicatedSubscriptions.lost_messages`
    reports the messages the middleware lost on the way (polled: an event handle in the executor's
    wait set would wake the executor at every message of the topic, with rmw_fastrtps).
    """

    msg_type: type
    name: str
    callback: Callable[..., None]
    qos: QoSProfile
    raw: bool = False
    with_info: bool = False
    count_lost: bool = False


@dataclass(frozen=True, eq=False)
class _Entry:
    handle: Any  # _rclpy.Subscription
    topic: Topic
    callback: Callable[..., None]
    name: str  # resolved
    lost_event: Any  # _rclpy.EventHandle of the messages lost, or None


class DedicatedSubscriptions:
    """``topic.callback(message)`` for every message of each of ``topics``, on one thread of their own.

    Parameters
    ----------
    node : the node that owns the subscriptions (name resolution, graph, logger).
    topics : the subscriptions, by priority: a pending message of an earlier one is always taken first.
    lock : the lock the node's other callbacks hold (every callback here holds it), or None when the
        callbacks are thread-safe.
    ordered : keep the priorities (above). ``False`` (a recorder of many topics): after each wake, the
        topics the wait found ready take turns, one message each, until all are empty or 16 rounds
        are done (then it waits again, so that a topic that was empty at the wake is not starved);
        a message then costs one take, not one per topic before it.
    gather : s to sleep after the messages of a wake are all handled, so that the next wake finds
        several (a recorder, for which latency does not matter: a wake costs more than a take); not
        while behind. 0: none.
    priority : SCHED_FIFO priority of the thread (:func:`kp_promp.runtime.realtime_scheduling`), 0: the
        normal policy. Refused by the system: a warning, and the thread runs under the normal policy.
    """

    def __init__(self, node: Node, topics: Sequence[Topic], lock: threading.Lock | threading.RLock | None = None,
                 ordered: bool = True, gather: float = 0.0, priority: int = 0):
        if not topics:
            raise ValueError("topics: name at least one")
        check_realtime_priority(priority)  # here, not in the thread, which would only log it
        self._priority = priority
        self._node = node
        self._lock = lock
        self._ordered = ordered
        self._gather = gather
        self._entries: list[_Entry] = []
        self._entries_lock = threading.Lock()  # add() from another thread
        self._wake = _rclpy.GuardCondition(node.context.handle)
        self._stopping = threading.Event()
        self._destroyed = False
        self.errors = 0  # callbacks that raised (logged, the thread went on)
        for topic in topics:
            self.add(topic)
        # not a daemon: the interpreter waits for it at exit rather than unloading the middleware under it (a
        # daemon thread inside rcl_wait at exit ends the process in std::terminate); it ends on destroy() or
        # within _WAKE_NS of the context's shutdown (rclpy's signal handler, run_node), woken at once here
        self._thread = threading.Thread(target=self._run, name=f"dedicated:{self.topic_names[-1]}")
        self._thread.start()
        node.context.on_shutdown(self._wake_up)

    @property
    def topic_names(self) -> tuple[str, ...]:
        """The resolved names of the topics, in their order."""
        with self._entries_lock:
            return tuple(entry.name for entry in self._entries)

    def add(self, topic: Topic) -> str:
        """Subscribe to one more topic (the last priority), also while the thread runs; its resolved name."""
        check_for_type_support(topic.msg_type)
        with self._node.handle:
            handle = _rclpy.Subscription(self._node.handle, topic.msg_type, topic.name, topic.qos.get_c_qos_profile())
        name = handle.get_topic_name()
        lost = None
        if topic.count_lost:
            with handle:
                lost = _rclpy.EventHandle(handle, QoSSubscriptionEventType.RCL_SUBSCRIPTION_MESSAGE_LOST)
        callback = topic.callback if self._lock is None else serialized(self._lock, topic.callback)
        with self._entries_lock:
            self._entries.append(_Entry(handle, topic, callback, name, lost))
        self._wake_up()  # the thread waits on the new one from its next wake on
        return name

    def get_publisher_count(self, index: int = 0) -> int:
        """Publishers matched by the subscription to ``topics[index]``."""
        with self._entries_lock:
            return self._entries[index].handle.get_publisher_count()

    def lost_messages(self) -> dict[str, int]:
        """Messages the middleware lost since the last call, per topic that counts them and lost some."""
        with self._entries_lock:
            entries = [entry for entry in self._entries if entry.lost_event is not None]
        lost = {}
        for entry in entries:
            with entry.lost_event:
                change = entry.lost_event.take_event().total_count_change
            if change:
                lost[entry.name] = change
        return lost

    def drain(self, received_before_ns: int, quiet: float, timeout: float) -> None:
        """Stop the thread, then handle on the calling thread every message received before ``received_before_ns``.

        A topic is through once a message received later comes (it is not handled) or none has come for
        ``quiet`` s: what was in flight at the stop gets in. ``received_before_ns`` is on the system clock,
        as the middleware's receive timestamps; ``timeout`` (s) bounds the whole. Call :meth:`destroy` after.
        """
        self._stop_thread()
        with self._entries_lock:
            open_ = list(self._entries)
        wait_set = _rclpy.WaitSet(len(open_), 0, 0, 0, 0, 0, self._node.context.handle)
        deadline = time.monotonic() + timeout
        while open_ and time.monotonic() < deadline:
            self._wait(wait_set, open_, int(quiet * 1e9))
            ready = self._ready(wait_set, open_)
            if not ready:
                return
            for entry in ready:
                while (taken := entry.handle.take_message(entry.topic.msg_type, entry.topic.raw)) is not None:
                    if taken[1]["received_timestamp"] >= received_before_ns:
                        open_.remove(entry)
                        break
                    self._call(entry, taken)

    def destroy(self, timeout: float = 2.0) -> None:
        """Stop the thread and destroy the subscriptions (idempotent)."""
        if self._destroyed:
            return
        self._destroyed = True
        self._stop_thread(timeout)
        with self._entries_lock:
            entries, self._entries = self._entries, []
        for entry in entries:
            if entry.lost_event is not None:
                entry.lost_event.destroy_when_not_in_use()
            entry.handle.destroy_when_not_in_use()
        self._wake.destroy_when_not_in_use()

    def _stop_thread(self, timeout: float = 2.0) -> None:
        self._stopping.set()
        self._wake_up()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    def _wake_up(self) -> None:
        try:
            self._wake.trigger_guard_condition()
        except Exception:  # noqa: BLE001 - destroyed, or the context is shut down: the thread sees it within _WAKE_NS
            pass

    def _wait(self, wait_set: Any, entries: Sequence[_Entry], timeout_ns: int, wake: Any = None) -> None:
        """Wait (the interpreter lock released) until one of ``entries`` has a message (or ``wake``)."""
        with contextlib.ExitStack() as in_use:  # none is destroyed while in use here
            wait_set.clear_entities()
            for entry in entries:
                in_use.enter_context(entry.handle)
                wait_set.add_subscription(entry.handle)
            if wake is not None:
                in_use.enter_context(wake)
                wait_set.add_guard_condition(wake)
            wait_set.wait(timeout_ns)

    @staticmethod
    def _ready(wait_set: Any, entries: Sequence[_Entry]) -> list[_Entry]:
        """Those of ``entries`` the last wait found with a message."""
        ready = set(wait_set.get_ready_entities("subscription"))
        return [entry for entry in entries if entry.handle.pointer in ready]

    def _run(self) -> None:
        if (problem := realtime_scheduling(self._priority)) is not None:
            self._node.get_logger().warning(f"{self.topic_names}: {problem}; the thread runs under the normal policy")
        context = self._node.context
        wait_set, size = None, -1
        while not self._stopping.is_set() and context.ok():
            try:
                with self._entries_lock:
                    entries = list(self._entries)
                if len(entries) != size:
                    wait_set, size = _rclpy.WaitSet(len(entries), 1, 0, 0, 0, 0, context.handle), len(entries)
                self._wait(wait_set, entries, _WAKE_NS, self._wake)
                if self._ordered:
                    while self._take_first_pending(entries):
                        pass
                elif ready := self._ready(wait_set, entries):  # (not a wake by add() or a stop)
                    # at most _TURNS rounds, then wait again: a topic empty at this wake is not starved by
                    # others that never empty (a flood faster than the callbacks; an event that waited past
                    # its lifespan would be gone)
                    for _ in range(_TURNS):
                        ready = [entry for entry in ready if self._take(entry)]
                        if not ready or self._stopping.is_set():
                            break
                    if self._gather > 0.0 and not ready:  # (not while behind)
                        self._stopping.wait(self._gather)
            except Exception as error:  # noqa: BLE001 - rcl errors once the context is shut down
                if self._stopping.is_set() or not context.ok():
                    return
                self._node.get_logger().error(f"{self.topic_names}: {error!r}", throttle_duration_sec=1.0)

    def _take_first_pending(self, entries: Sequence[_Entry]) -> bool:
        """Take and handle the next message of the first topic that has one; False when none has."""
        for entry in entries:
            if self._stopping.is_set():
                return False
            if self._take(entry):
                return True
        return False

    def _take(self, entry: _Entry) -> bool:
        """Take and handle one message of ``entry``; False when it has none."""
        taken = entry.handle.take_message(entry.topic.msg_type, entry.topic.raw)
        if taken is None:
            return False
        self._call(entry, taken)
        return True

    def _call(self, entry: _Entry, taken: tuple[Any, dict]) -> None:
        try:
            entry.callback(*taken) if entry.topic.with_info else entry.callback(taken[0])
        except Exception as error:  # noqa: BLE001 - never let one message end the 1 kHz path
            self.errors += 1
            self._node.get_logger().error(f"{entry.name}: callback failed: {error!r}", throttle_duration_sec=1.0)
