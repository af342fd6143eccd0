"""kp_promp.ros.dedicated: a subscription on a thread of its own, over real DDS (two nodes of two contexts)."""

import threading
import time

import pytest
import rclpy
from rclpy.context import Context
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int64

from kp_promp.ros.dedicated import DedicatedSubscriptions, Topic, serialized

TIMEOUT = 30.0  # s, a hang guard: each wait ends on the event it waits for
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)  # none lost


@pytest.fixture
def node():
    """A node in a namespace, in a context of its own (so that a test can shut it down)."""
    context = Context()
    rclpy.init(args=["--ros-args", "-r", "__ns:=/robot1", "-r", "counts:=renamed"], context=context)
    node = rclpy.create_node("dedicated_test", context=context)
    yield node
    node.destroy_node()
    rclpy.try_shutdown(context=context)


class Received:
    """What the callback saw: the values, its threads, whether it held the lock; ``fail_on`` raises once."""

    def __init__(self, lock=None, fail_on=None):
        self.values, self.threads, self.locked = [], set(), []
        self.lock, self.fail_on = lock, fail_on
        self.changed = threading.Condition()

    def __call__(self, message: Int64) -> None:
        self.threads.add(threading.current_thread().name)
        if self.lock is not None:
            self.locked.append(self.lock.locked())
        if message.data == self.fail_on:
            self.fail_on = None
            raise RuntimeError("a bug in the callback")
        with self.changed:
            self.values.append(message.data)
            self.changed.notify_all()

    def wait_for(self, count: int) -> bool:
        with self.changed:
            return self.changed.wait_for(lambda: len(self.values) >= count, TIMEOUT)


def publish_until_matched(ros, subscription, topic: str):
    publisher = ros.node.create_publisher(Int64, topic, RELIABLE)
    assert ros.spin_until(lambda: publisher.get_subscription_count() > 0
                          and subscription.get_publisher_count() > 0, TIMEOUT)
    return publisher


def test_every_message_arrives_in_order_on_its_thread_with_the_names_resolved(ros, node):
    received = Received()
    subscription = DedicatedSubscriptions(node, [Topic(Int64, "counts", received, RELIABLE)])
    try:
        assert subscription.topic_names == ("/robot1/renamed",)  # the namespace and the remapping, as rcl does
        publisher = publish_until_matched(ros, subscription, "/robot1/renamed")
        for value in range(200):
            publisher.publish(Int64(data=value))
        assert received.wait_for(200)
        assert received.values == list(range(200))  # none lost (keep all), none reordered
        assert received.threads == {"dedicated:/robot1/renamed"}
    finally:
        subscription.destroy()


def test_a_failing_callback_is_logged_and_the_next_message_still_arrives(ros, node):
    received = Received(fail_on=1)
    subscription = DedicatedSubscriptions(node, [Topic(Int64, "counts", received, RELIABLE)])
    try:
        publisher = publish_until_matched(ros, subscription, "/robot1/renamed")
        for value in range(3):
            publisher.publish(Int64(data=value))
        assert received.wait_for(2)
        assert received.values == [0, 2] and subscription.errors == 1
    finally:
        subscription.destroy()


def test_the_callback_holds_the_lock_that_the_executor_callbacks_hold(ros, node):
    lock = threading.Lock()
    received = Received(lock=lock)
    subscription = DedicatedSubscriptions(node, [Topic(Int64, "counts", received, RELIABLE)], lock)
    try:
        publisher = publish_until_matched(ros, subscription, "/robot1/renamed")
        with lock:  # while another callback runs, none is delivered
            publisher.publish(Int64(data=7))
            ros.spin_for(0.2)
            assert received.values == []
        assert received.wait_for(1) and received.values == [7] and received.locked == [True]
    finally:
        subscription.destroy()
    inside = []
    serialized(lock, lambda: inside.append(lock.locked()))()
    assert not lock.locked()
    assert inside == [True]


def test_destroy_and_shutdown_end_the_thread(ros, node):
    subscription = DedicatedSubscriptions(node, [Topic(Int64, "counts", Received(), RELIABLE)])
    publisher = publish_until_matched(ros, subscription, "/robot1/renamed")
    subscription.destroy()
    assert not subscription._thread.is_alive()
    assert ros.spin_until(lambda: publisher.get_subscription_count() == 0, TIMEOUT)
    subscription.destroy()  # idempotent

    other = DedicatedSubscriptions(node, [Topic(Int64, "counts", Received(), RELIABLE)])
    rclpy.shutdown(context=node.context)  # as rclpy's signal handler or run_node does
    other._thread.join(TIMEOUT)
    assert not other._thread.is_alive()
    other.destroy()


def test_a_pending_message_of_an_earlier_topic_is_taken_first(ros, node):
    """Priorities: held in the callback of the first message, the thread finds two of the later topic
    and one of the earlier one (published last) pending; it takes the earlier topic's first."""
    order, entered, release = [], threading.Event(), threading.Event()

    def hold_first(topic: str):
        def callback(message: Int64) -> None:
            order.append((topic, message.data))
            if len(order) == 1:
                entered.set()
                assert release.wait(TIMEOUT)
        return callback

    subscriptions = DedicatedSubscriptions(node, [Topic(Int64, "poses", hold_first("poses"), RELIABLE),
                                                  Topic(Int64, "states", hold_first("states"), RELIABLE)])
    try:
        seen = {"/robot1/poses": [], "/robot1/states": []}  # what this process's own subscribers got
        publishers = {}
        for topic in seen:
            ros.node.create_subscription(Int64, topic, lambda m, t=topic: seen[t].append(m.data), RELIABLE)
            publishers[topic] = ros.node.create_publisher(Int64, topic, RELIABLE)
        assert ros.spin_until(lambda: all(p.get_subscription_count() == 2 for p in publishers.values())
                              and subscriptions.get_publisher_count(0) == subscriptions.get_publisher_count(1) == 1,
                              TIMEOUT)
        publishers["/robot1/states"].publish(Int64(data=0))
        assert entered.wait(TIMEOUT)  # the thread is inside the callback of state 0
        publishers["/robot1/states"].publish(Int64(data=1))
        publishers["/robot1/states"].publish(Int64(data=2))
        publishers["/robot1/poses"].publish(Int64(data=3))
        assert ros.spin_until(lambda: seen["/robot1/poses"] == [3] and len(seen["/robot1/states"]) == 3, TIMEOUT)
        ros.spin_for(0.2)  # (delivered here; a margin for the other subscription of the same publishers)
        release.set()
        assert ros.spin_until(lambda: len(order) == 4, TIMEOUT)
        assert order == [("states", 0), ("poses", 3), ("states", 1), ("states", 2)]
    finally:
        release.set()
        subscriptions.destroy()


def test_a_recorders_subscriptions_take_turns_raw_with_their_info_also_when_added_later(ros, node):
    """ordered=False, raw, with_info, add() while the thread runs: every message of every topic, in order per
    topic, as CDR bytes with the middleware's timestamps; nothing is counted lost (reliable, keep all)."""
    from rclpy.serialization import deserialize_message
    got = {"a": [], "b": []}
    changed = threading.Condition()

    def record(topic):
        def callback(data: bytes, info: dict) -> None:
            assert isinstance(data, bytes) and 0 < info["source_timestamp"] <= info["received_timestamp"]
            with changed:
                got[topic].append(deserialize_message(data, Int64).data)
                changed.notify_all()
        return callback

    subscriptions = DedicatedSubscriptions(
        node, [Topic(Int64, "a", record("a"), RELIABLE, raw=True, with_info=True, count_lost=True)],
        ordered=False, gather=0.002)
    try:
        first = publish_until_matched(ros, subscriptions, "/robot1/a")
        assert subscriptions.add(Topic(Int64, "b", record("b"), RELIABLE, raw=True, with_info=True,
                                       count_lost=True)) == "/robot1/b"
        assert subscriptions.topic_names == ("/robot1/a", "/robot1/b")
        second = ros.node.create_publisher(Int64, "/robot1/b", RELIABLE)
        assert ros.spin_until(lambda: second.get_subscription_count() and subscriptions.get_publisher_count(1), TIMEOUT)
        for k in range(300):
            first.publish(Int64(data=k))
            if k % 3 == 0:
                second.publish(Int64(data=k))
        with changed:
            assert changed.wait_for(lambda: len(got["a"]) == 300 and len(got["b"]) == 100, TIMEOUT), got
        assert got == {"a": list(range(300)), "b": list(range(0, 300, 3))}
        assert subscriptions.lost_messages() == {} and subscriptions.errors == 0
    finally:
        subscriptions.destroy()


def test_drain_handles_what_was_received_before_the_stop_and_nothing_after(ros, node):
    """With a long gather the thread sleeps after message 0: 1-9 wait in the queue (delivered: acknowledged),
    10-14 come after the stop. drain() stops the thread and handles 1-9 on the calling thread, not 10-14."""
    from rclpy.duration import Duration
    received = Received()
    subscriptions = DedicatedSubscriptions(node, [Topic(Int64, "counts", received, RELIABLE)], ordered=False,
                                           gather=TIMEOUT)
    try:
        publisher = publish_until_matched(ros, subscriptions, "/robot1/renamed")
        publisher.publish(Int64(data=0))
        assert received.wait_for(1)
        for k in range(1, 10):
            publisher.publish(Int64(data=k))
        assert publisher.wait_for_all_acked(Duration(seconds=TIMEOUT))  # in the subscription's queue
        stopped = time.time_ns()
        for k in range(10, 15):
            publisher.publish(Int64(data=k))
        assert publisher.wait_for_all_acked(Duration(seconds=TIMEOUT))
        subscriptions.drain(stopped, quiet=0.05, timeout=TIMEOUT)
        assert received.values == list(range(10))  # (1-9 on this thread, unless the thread took them before its sleep)
    finally:
        subscriptions.destroy()


def test_a_topic_that_was_empty_at_a_wake_gets_its_turn_while_another_never_empties(ros, node):
    """ordered=False: a flood on ``a`` that the (slow) callback never catches up with must not starve ``b``,
    whose message came after the wake: it is handled while the flood goes on (a recorder's events among
    its 1 kHz topics; an event that waits longer than its lifespan is gone)."""
    flooding, seen_b = threading.Event(), threading.Event()
    during_flood = []
    depth = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.RELIABLE)

    def slow_a(message: Int64) -> None:
        time.sleep(0.001)  # the load: slower than the flood comes

    def on_b(message: Int64) -> None:
        during_flood.append(flooding.is_set())
        seen_b.set()

    subscriptions = DedicatedSubscriptions(node, [Topic(Int64, "a", slow_a, depth), Topic(Int64, "b", on_b, depth)],
                                           ordered=False, gather=0.002)
    try:
        a = ros.node.create_publisher(Int64, "/robot1/a", depth)
        b = ros.node.create_publisher(Int64, "/robot1/b", depth)
        assert ros.spin_until(lambda: a.get_subscription_count() and b.get_subscription_count()
                              and subscriptions.get_publisher_count(0) and subscriptions.get_publisher_count(1),
                              TIMEOUT)

        def flood() -> None:
            k = 0
            while not seen_b.is_set() and k < 100_000:  # (a hang guard: about TIMEOUT at this rate)
                a.publish(Int64(data=k))
                k += 1
                time.sleep(0.0002)
            flooding.clear()

        flooding.set()
        flooder = threading.Thread(target=flood)
        flooder.start()
        for _ in range(200):  # a backlog on a first
            a.publish(Int64(data=-1))
        b.publish(Int64(data=1))
        assert seen_b.wait(TIMEOUT)
        flooder.join(TIMEOUT)
        assert during_flood == [True], "b waited until the flood on a ended"
    finally:
        flooding.clear()
        seen_b.set()
        subscriptions.destroy()
