"""Process-level settings: small dense linear algebra, real-time scheduling of a thread, CPU wake-up
latency, the CPUs a process runs on.

Every matrix in this package is tiny (at most a few hundred rows). Multi-threaded
OpenBLAS only adds synchronisation to such calls, and when other processes load the
cores its spinning threads make them up to 20 times slower (measured on 2 cores with
SLSQP). The public solvers therefore run with one BLAS thread, and the executables
set it once for the whole process.

A 1 kHz control thread on a real arm runs under a real-time policy (libfranka raises its own
thread to SCHED_FIFO and refuses to run without it unless told to ignore it; franka_ros2 asks
for a PREEMPT_RT kernel and an ``rtprio`` limit for the user): :func:`realtime_scheduling`.

A thread that waits for the next joint state leaves its CPU idle most of each millisecond, and
an idle CPU halts: waking it, and running the next cycle on what the halt left of its caches,
is slow (measured here, a VM with the ``haltpoll`` idle driver: a fixed numpy workload takes
1.7 times as long right after a 1 ms sleep as back to back). Real-time set-ups keep the CPUs
out of such idle states while the loop runs, with a PM QoS request on ``/dev/cpu_dma_latency``
(``cyclictest`` makes one by default; tuned's ``latency-performance`` profile too):
:func:`request_cpu_latency`. It costs power, and holds for the whole machine while it is open.

Two 1 kHz processes on the same CPUs (the sim and the controller, or a robot's control loop and
the controller) also take each other's CPU at the wrong moment and run on each other's caches;
real-time set-ups give each its own core (``isolcpus``, ros2_control's ``cpu_affinity``):
:func:`pin_process`.
"""

from __future__ import annotations

import os
import struct
from functools import lru_cache
from typing import Sequence

__all__ = ["CpuLatencyRequest", "check_cpu_affinity", "check_cpu_latency", "check_realtime_priority", "pin_process",
           "realtime_scheduling", "request_cpu_latency", "single_threaded_blas"]

#: SCHED_FIFO priorities a thread may ask for (Linux: 1-99; 0 asks for none)
REALTIME_PRIORITIES = (0, 99)
#: CPU wake-up latencies (us) a PM QoS request may ask for: -1 asks for none; the kernel's default,
#: no limit, is 2e9 (PM_QOS_CPU_LATENCY_DEFAULT_VALUE)
CPU_LATENCIES = (-1, 2_000_000_000)
#: Linux's PM QoS interface for the CPU wake-up latency: a request lasts while its file is open
CPU_LATENCY_DEVICE = "/dev/cpu_dma_latency"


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


def check_cpu_latency(microseconds: int) -> None:
    """Raise ValueError unless ``microseconds`` is one :func:`request_cpu_latency` takes."""
    if not CPU_LATENCIES[0] <= microseconds <= CPU_LATENCIES[1]:
        raise ValueError(f"CPU latency: {microseconds} us is outside {CPU_LATENCIES[0]}..{CPU_LATENCIES[1]}")


class CpuLatencyRequest:
    """A PM QoS request in force: no CPU enters an idle state slower to leave than its limit until
    :meth:`close` (or the process's end, when the kernel closes the file)."""

    def __init__(self, descriptor: int, microseconds: int):
        self._descriptor: int | None = descriptor
        self.microseconds = microseconds

    def close(self) -> None:
        """End the request (idempotent)."""
        if self._descriptor is not None:
            os.close(self._descriptor)
            self._descriptor = None

    def __enter__(self) -> "CpuLatencyRequest":
        return self

    def __exit__(self, *_exc) -> None:
        self.close()


def request_cpu_latency(microseconds: int, device: str = CPU_LATENCY_DEVICE
                        ) -> tuple[CpuLatencyRequest | None, str | None]:
    """Keep every CPU out of idle states that take longer than ``microseconds`` to wake from.

    0 keeps them polling instead of halting; -1 makes no request. Returns the request in force
    (close it to end it) and None, or None and why not (e.g. the permission that is missing):
    the caller warns and runs on without it.
    """
    check_cpu_latency(microseconds)
    if microseconds < 0:
        return None, None
    try:
        descriptor = os.open(device, os.O_WRONLY | os.O_CLOEXEC)
    except FileNotFoundError:
        return None, f"CPU latency request: {device} does not exist (no PM QoS on this system)"
    except PermissionError:
        return None, (f"CPU latency request: writing {device} is not permitted (root, or a udev rule giving "
                      "this user's group write access)")
    try:
        os.write(descriptor, struct.pack("=i", microseconds))  # the kernel reads a native s32
    except OSError as error:
        os.close(descriptor)
        return None, f"CPU latency request of {microseconds} us refused by {device}: {error}"
    return CpuLatencyRequest(descriptor, microseconds), None


def check_cpu_affinity(cpus: Sequence[int]) -> str | None:
    """Why ``cpus`` are not CPU numbers of this machine (0..n-1), or None."""
    count = os.cpu_count() or 1
    wrong = sorted({int(cpu) for cpu in cpus if not 0 <= int(cpu) < count})
    return f"CPUs {wrong} do not exist: this machine has CPUs 0..{count - 1}" if wrong else None


def pin_process(cpus: Sequence[int]) -> str | None:
    """Run every thread of this process (the middleware's too), and the threads they start later, on
    ``cpus`` only; empty: leave them as they are.

    Returns None on success, else why not (a CPU this process may not use, e.g. outside its
    cgroup's set): the caller warns and runs on as it was. Linux only.
    """
    if not cpus:
        return None
    if (problem := check_cpu_affinity(cpus)) is not None:
        return problem
    if not hasattr(os, "sched_setaffinity"):
        return "this platform has no sched_setaffinity"
    wanted, allowed = {int(cpu) for cpu in cpus}, os.sched_getaffinity(0)
    if not wanted <= allowed:
        return f"CPUs {sorted(wanted - allowed)} are not available to this process (it may use {sorted(allowed)})"
    pinned: set[int] = set()
    while threads := {int(tid) for tid in os.listdir("/proc/self/task")} - pinned:  # until none started meanwhile
        for tid in threads:
            try:
                os.sched_setaffinity(tid, wanted)  # a thread id: that thread (Linux)
            except ProcessLookupError:  # ended meanwhile
                pass
        pinned |= threads
    return None
