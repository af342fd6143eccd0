"""Process-level settings: small dense linear algebra, real-time scheduling of a thread.

Every matrix in this package is tiny (at most a few hundred rows). Multi-threaded
OpenBLAS only adds synchronisation to such calls, and when other processes load the
cores its spinning threads make them up to 20 times slower (measured on 2 cores with
SLSQP). The public solvers therefore run with one BLAS thread, and the executables
set it once for the whole process.

A 1 kHz control thread on a real arm runs under a real-time policy (libfranka raises its own
thread to SCHED_FIFO and refuses to run without it unless told to ignore it; franka_ros2 asks
for a PREEMPT_RT kernel and an ``rtprio`` limit for the user): :func:`realtime_scheduling`.
"""

from __future__ import annotations

import os
from functools import lru_cache

__all__ = ["check_realtime_priority", "realtime_scheduling", "single_threaded_blas"]

#: SCHED_FIFO priorities a thread may ask for (Linux: 1-99; 0 asks for none)
REALTIME_PRIORITIES = (0, 99)


@lru_cache(maxsize=1)
def _controller():
    from threadpoolctl import ThreadpoolController
    return ThreadpoolController()  # finding the loaded BLAS libraries is the slow part: once


def single_threaded_blas():
    """Limit BLAS to one thread; a context manager, or kept alive for the whole process."""
    return _controller().limit(limits=1, user_api="blas")


def check_realtime_priority(priority: int) -> None:
    """Raise ValueError unless ``priority`` is one :func:`realtime_scheduling` takes (0-99)."""
    if not REALTIME_PRIORITIES[0] <= priority <= REALTIME_PRIORITIES[1]:
        raise ValueError(f"priority: {priority} is outside {REALTIME_PRIORITIES[0]}..{REALTIME_PRIORITIES[1]}")


def realtime_scheduling(priority: int) -> str | None:
    """Run the calling thread under SCHED_FIFO at ``priority`` (1-99; 0: leave it as it is).

    Returns None on success (or for 0), else why not, e.g. the permission that is missing:
    the caller warns and runs on under the normal policy.
    """
    check_realtime_priority(priority)
    if priority == 0:
        return None
    if not hasattr(os, "sched_setscheduler"):
        return "this platform has no sched_setscheduler"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))  # 0: the calling thread (Linux)
    except PermissionError:
        return (f"SCHED_FIFO priority {priority} not permitted: allow it with an rtprio limit for this user "
                f"(/etc/security/limits.conf, `ulimit -r` shows it: {_rtprio_limit()}) or CAP_SYS_NICE")
    except OSError as error:
        return f"SCHED_FIFO priority {priority}: {error}"
    return None


def _rtprio_limit() -> str:
    import resource
    soft, _ = resource.getrlimit(resource.RLIMIT_RTPRIO)
    return "unlimited" if soft == resource.RLIM_INFINITY else str(soft)
