"""Helpers for tests over real DDS: node processes, and spinning until something holds.

Never sleep for a fixed time waiting on discovery: spin the test's own executor until
the condition holds (rclpy's spin_until_future_complete is slow in 7.1.6).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

from kp_promp.ros.client import RosClient

VENV_BIN = Path(sys.executable).parent


def node_lines(output: str) -> list[str]:
    """The lines of a process's output that are the node's own.

    Fast DDS may add one: a shared-memory port lock left by a process killed earlier (some tests SIGKILL
    nodes on purpose) is reported ("RTPS_TRANSPORT_SHM Error ... open_and_lock_file failed"), then taken over.
    """
    return [line for line in output.strip().splitlines() if "RTPS_TRANSPORT_SHM" not in line]


class NodeProcess:
    """A console script of this package running as a child process, logging to a file."""

    def __init__(self, executable: str, args: list[str], log_path: Path, env: dict | None = None):
        self.name = executable
        self.log_path = log_path
        self._log = open(log_path, "wb")
        command = [str(VENV_BIN / executable), *args]
        # the environment is inherited whole (the ROS wheels' bootstrapper needs it), and so is the
        # test run's lock on its ROS domain (conftest.py)
        lock = int(os.environ["KP_PROMP_TEST_DOMAIN_LOCK_FD"])
        self.popen = subprocess.Popen(command, stdout=self._log, stderr=subprocess.STDOUT,
                                      env={**os.environ, **(env or {})}, start_new_session=True, pass_fds=(lock,))

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text(errors="replace")

    def stop(self, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
        """Send ``sig`` and wait; escalate to SIGKILL after ``timeout``. Returns the exit code."""
        if self.alive():
            self.popen.send_signal(sig)
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait(5)
        self._log.close()
        return self.popen.returncode

    def kill(self) -> int:
        return self.stop(signal.SIGKILL)


class RosTestNode(RosClient):
    """The test process's own rclpy node (see :class:`kp_promp.ros.client.RosClient`)."""

    def __init__(self, name: str = "test_node"):
        super().__init__(name)


def realtime_permitted() -> bool:
    """Whether this machine lets a thread of this user run under SCHED_FIFO (probed on a thread of its own)."""
    from kp_promp.runtime import realtime_scheduling
    result = []
    probe = threading.Thread(target=lambda: result.append(realtime_scheduling(1) is None))
    probe.start()
    probe.join()
    return result[0]


def holds_cpu_latency_request(pid: int) -> bool:
    """Whether process ``pid`` has the PM QoS device open (kp_promp.runtime.request_cpu_latency): a request in force."""
    from kp_promp.runtime import CPU_LATENCY_DEVICE
    links = []
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            links.append(os.readlink(f"/proc/{pid}/fd/{fd}"))
        except FileNotFoundError:  # closed meanwhile
            pass
    return CPU_LATENCY_DEVICE in links


def thread_cpus(pid: int) -> set[tuple[int, ...]]:
    """The distinct CPU sets the threads of process ``pid`` may run on."""
    cpus = set()
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            cpus.add(tuple(sorted(os.sched_getaffinity(int(tid)))))
        except ProcessLookupError:  # ended meanwhile
            pass
    return cpus


#: The CPU a node test pins a node to: the last one this process may use (the test runner's workers go on using all)
PIN_CPU = max(os.sched_getaffinity(0))


def cpu_latency_permitted() -> bool:
    """Whether this machine lets this user make a PM QoS CPU latency request (tried and ended at once)."""
    from kp_promp.runtime import request_cpu_latency
    request, _ = request_cpu_latency(0)
    if request is None:
        return False
    request.close()
    return True


def fifo_priorities(pid: int) -> list[int]:
    """The SCHED_FIFO priorities of the threads of process ``pid`` that run under that policy."""
    priorities = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            if os.sched_getscheduler(int(tid)) == os.SCHED_FIFO:
                priorities.append(os.sched_getparam(int(tid)).sched_priority)
        except ProcessLookupError:  # ended meanwhile
            pass
    return sorted(priorities)
