"""A ROS client for scripts and tests: own context, node and executor, spin until done.

rclpy 7.1.6's ``spin_until_future_complete`` is slow, and a blocking service call from
inside a callback of a single-threaded executor deadlocks; :class:`RosClient` spins its
own executor until a condition holds instead, and never waits on a fixed sleep for
discovery.
"""

from __future__ import annotations

import time
from typing import Callable

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

__all__ = ["RosClient"]


class RosClient:
    """An rclpy context with one node and an executor of its own."""

    def __init__(self, name: str = "kp_promp_client"):
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node(name, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin_until(self, predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
        """Spin until ``predicate()`` is true; False on timeout."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.01)
        return predicate()

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def call(self, srv_type, name: str, request=None, timeout: float = 15.0):
        """Call a service and return the response (waits for the server first)."""
        client = self.node.create_client(srv_type, name)
        try:
            if not self.spin_until(client.service_is_ready, timeout):
                raise TimeoutError(f"service {name} not available after {timeout} s")
            future = client.call_async(request if request is not None else srv_type.Request())
            if not self.spin_until(future.done, timeout):
                raise TimeoutError(f"service {name} did not answer within {timeout} s")
            return future.result()
        finally:
            self.node.destroy_client(client)

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)

    def __enter__(self) -> RosClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
