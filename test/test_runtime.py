"""kp_promp.runtime: real-time scheduling of the calling thread (BLAS threads: test_isolation.py)."""

import os
import threading

import pytest

from kp_promp.runtime import realtime_scheduling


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
