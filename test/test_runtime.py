"""kp_promp.runtime: real-time scheduling of the calling thread, the CPU wake-up latency request
(BLAS threads: test_isolation.py)."""

import os
import struct
import threading

import pytest

from kp_promp.runtime import CPU_LATENCY_DEVICE, realtime_scheduling, request_cpu_latency


def on_a_thread(function):
    """``function()`` on a new thread: its result and the thread's policy and priority after it."""
    out = []

    def run():
        result = function()
        out.append((result, os.sched_getscheduler(0), os.sched_getparam(0).sched_priority))
    thread = threading.Thread(target=run)
    thread.start()
    thread.join()
    return out[0]


def test_priority_zero_leaves_the_thread_alone_and_out_of_range_is_refused():
    assert on_a_thread(lambda: realtime_scheduling(0)) == (None, os.SCHED_OTHER, 0)
    for bad in (-1, 100):
        with pytest.raises(ValueError, match="outside 0..99"):
            realtime_scheduling(bad)


def test_the_thread_runs_under_sched_fifo_or_is_told_why_not():
    problem, policy, priority = on_a_thread(lambda: realtime_scheduling(3))
    if problem is None:
        assert (policy, priority) == (os.SCHED_FIFO, 3)
    else:  # a machine without the permission: the reason names it, the thread is unchanged
        assert "not permitted" in problem and "rtprio" in problem and policy == os.SCHED_OTHER
    assert os.sched_getscheduler(0) == os.SCHED_OTHER  # only that thread


def current_cpu_latency() -> int:
    """The PM QoS CPU latency limit in force (us): reading the device gives the strictest request."""
    with open(CPU_LATENCY_DEVICE, "rb") as device:
        return struct.unpack("=i", device.read(4))[0]


def test_a_cpu_latency_request_holds_until_closed_or_is_told_why_not():
    request, problem = request_cpu_latency(0)
    if request is None:  # a machine without the device or the permission: the reason names it
        assert problem is not None and CPU_LATENCY_DEVICE in problem
        return
    with request:
        assert problem is None and request.microseconds == 0
        assert current_cpu_latency() == 0  # the strictest of all requests: ours
        descriptor = request._descriptor
    with pytest.raises(OSError):  # closed: the kernel dropped the request with the file
        os.fstat(descriptor)
    request.close()  # again: nothing happens


def test_no_cpu_latency_request_for_minus_one_and_the_range_is_checked(tmp_path):
    assert request_cpu_latency(-1) == (None, None)
    for bad in (-2, 2_000_000_001):
        with pytest.raises(ValueError, match="outside -1..2000000000"):
            request_cpu_latency(bad)
    request, problem = request_cpu_latency(10, device=str(tmp_path / "absent"))
    assert request is None and "does not exist" in problem
