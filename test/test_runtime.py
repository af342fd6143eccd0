"""kp_promp.runtime: real-time scheduling of the calling thread, the CPU wake-up latency request
(BLAS threads: test_isolation.py)."""

import os
import struct
import subprocess
import sys
import threading

import pytest

from kp_promp.runtime import CPU_LATENCY_DEVICE, check_cpu_affinity, realtime_scheduling, request_cpu_latency
from ros_testing import holds_cpu_latency_request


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
        assert holds_cpu_latency_request(os.getpid())
    assert not holds_cpu_latency_request(os.getpid())  # closed: the kernel dropped the request with the file
    request.close()  # again: nothing happens


def test_no_cpu_latency_request_for_minus_one_and_the_range_is_checked(tmp_path):
    assert request_cpu_latency(-1) == (None, None)
    for bad in (-2, 2_000_000_001):
        with pytest.raises(ValueError, match="outside -1..2000000000"):
            request_cpu_latency(bad)
    request, problem = request_cpu_latency(10, device=str(tmp_path / "absent"))
    assert request is None and "does not exist" in problem


#: In a process of its own (pinning this one would pin the test run): a thread started before, the
#: call, a thread started after; every thread's CPUs, then a CPU the process may not use.
PIN_SCRIPT = """
import json, os, sys, threading
from kp_promp.runtime import pin_process
first, last = int(sys.argv[1]), int(sys.argv[2])
stop = threading.Event()
before = threading.Thread(target=stop.wait); before.start()
result = {"problem": pin_process([last])}
after = threading.Thread(target=stop.wait); after.start()
result["cpus"] = sorted({tuple(sorted(os.sched_getaffinity(int(t)))) for t in os.listdir("/proc/self/task")})
for tid in os.listdir("/proc/self/task"):
    os.sched_setaffinity(int(tid), {first})
result["refused"] = pin_process([last])
stop.set()
print(json.dumps(result))
"""


@pytest.mark.skipif(not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
                    reason="needs 2 CPUs this process may use (Linux)")
def test_pin_process_pins_every_thread_and_those_started_later_or_says_why_not():
    import json
    first, last = min(os.sched_getaffinity(0)), max(os.sched_getaffinity(0))
    out = subprocess.run([sys.executable, "-c", PIN_SCRIPT, str(first), str(last)], capture_output=True, text=True,
                         check=True).stdout
    result = json.loads(out)
    assert result["problem"] is None and result["cpus"] == [[last]]
    assert f"CPUs [{last}] are not available to this process (it may use [{first}])" == result["refused"]


def test_cpu_numbers_beyond_the_machine_are_refused():
    count = os.cpu_count()
    assert check_cpu_affinity([0, count - 1]) is None
    assert check_cpu_affinity([count, -1]) == f"CPUs [-1, {count}] do not exist: this machine has CPUs 0..{count - 1}"
