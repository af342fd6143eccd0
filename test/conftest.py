"""Test isolation for every run (see docs/design.md, "Test isolation").

Each pytest process takes a ROS domain of its own (1..101) by holding an exclusive lock
file for it, and keeps discovery on localhost, so concurrent runs never see each other
or the network. The nodes a test starts hold the same lock (the descriptor is passed on to
them), so a domain stays taken while any of them runs, even after its pytest was killed. With
pytest-xdist every worker is such a process: the workers inherit the
environment of the process that starts them, so the domain is claimed afresh in each, never
taken over from the environment. Child processes (the nodes under test) inherit the
environment whole.
"""

import fcntl
import hashlib
import os
import random
import tempfile

_domain_lock = None
#: The environment variable that names the descriptor of this process's domain lock.
DOMAIN_LOCK_FD = "KP_PROMP_TEST_DOMAIN_LOCK_FD"


def _claim_domain() -> int:
    global _domain_lock
    candidates = list(range(1, 102))
    random.Random(os.getpid()).shuffle(candidates)
    for domain in candidates:
        handle = open(os.path.join(tempfile.gettempdir(), f"kp_promp_ros_domain_{domain}.lock"), "w")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        _domain_lock = handle  # held (and released by the OS) for the life of this process
        # and of every node it starts (ros_testing.NodeProcess passes the descriptor on): a node left
        # running by a killed run keeps its domain taken, so no later run shares a domain with it
        os.environ[DOMAIN_LOCK_FD] = str(handle.fileno())
        return domain
    raise RuntimeError("all ROS domains 1..101 are taken by other test runs")


os.environ["ROS_DOMAIN_ID"] = str(_claim_domain())
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_STATIC_PEERS", None)
os.environ.setdefault("MUJOCO_GL", "osmesa")


import pytest  # noqa: E402


#: Modules run first, longest first: with ``--dist loadscope --no-loadscope-reorder`` (the Makefile)
#: each worker takes a whole module (so a module-scoped fixture runs once) in this order, so that
#: the long ones start at once and the short ones fill the end, instead of one long module running
#: on alone at the end while the other worker idles. Seconds measured on a 2-core machine.
LONG_MODULES = ("test_study.py",  # ~280 s: the quick study (its pool of 2 shares the cores with the other worker)
                "test_integration.py",  # ~230 s: the end-to-end demo
                )


def pytest_collection_modifyitems(config, items):
    def rank(item) -> int:
        name = item.path.name
        return LONG_MODULES.index(name) if name in LONG_MODULES else len(LONG_MODULES)
    items.sort(key=rank)  # stable: the order within a module, and of the other modules, is kept


def pytest_sessionstart(session):
    """Compile the numba kernels (kp_promp.kernels) into numba's cache once, before any node starts.

    kp_controller compiles them before it subscribes: from the cache that takes seconds, but after a
    change of kp_promp/kernels.py (or in a fresh clone) a minute or more on a loaded machine, longer
    than the tests wait for a node. One process of this tree compiles (a lock file), the others
    (xdist's workers) then load the cache.
    """
    from kp_promp import kernels
    tree = hashlib.sha1(os.path.abspath(kernels.__file__).encode()).hexdigest()[:12]
    with open(os.path.join(tempfile.gettempdir(), f"kp_promp_numba_warm_up_{tree}.lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        kernels.warm_up()


def pytest_unconfigure(config):
    if _domain_lock is not None:
        _domain_lock.close()  # the domain is free again (the OS would release it at exit anyway)


@pytest.fixture
def ros():
    """The test's own rclpy node (see ros_testing.RosTestNode)."""
    from ros_testing import RosTestNode
    node = RosTestNode()
    yield node
    node.close()


@pytest.fixture
def launch(tmp_path):
    """Start console scripts as processes; all are stopped (SIGINT, then SIGKILL) at the end.

    ``launch("kp_recorder", "--ros-args", "-p", "x:=1")`` returns a NodeProcess.
    """
    from ros_testing import NodeProcess
    started = []

    def start(executable, *args, env=None):
        process = NodeProcess(executable, list(args), tmp_path / f"{executable}-{len(started)}.log", env)
        started.append(process)
        return process

    yield start
    for process in reversed(started):
        process.stop()
