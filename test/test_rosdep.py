"""package.xml and rosdep: every key resolves for Jazzy on Ubuntu noble, every import has its key.

``rosdep install --from-paths .`` needs every dependency key of package.xml to be a rosdep
key with a rule for the platform. ``test/data/rosdep_snapshot.yaml`` holds, for each key the
package uses, its entry as the ros/rosdistro repository had it at one commit (the file that
defines it and its ubuntu/noble rule), and the Python packages that have no key there. These
tests check package.xml against that snapshot (no network, no rosdep needed) and the code's
imports against package.xml:

* every key of package.xml is in the snapshot with a rule for ubuntu noble, and the snapshot
  holds no key package.xml does not use (a stale entry would hide a removed dependency);
* every import of a third-party module in ``kp_promp/``, ``sim_bridge/`` and ``launch/`` maps
  (:data:`MODULE_KEYS`) to a key package.xml declares for run time, or is one of the packages
  the snapshot lists as not in rosdep (installed with pip, pinned in requirements/); the
  tests' imports map to run-time or test keys;
* every declared key is used: by an import, or for a reason :data:`USED_WITHOUT_IMPORT` names
  and the test finds in the file it names.

Not seen: a module imported under a computed name. The one such import,
``kp_promp/ros/bag/definitions.py``'s message classes of recorded types, loads whatever message
packages a bag holds, which are the recording's dependencies rather than this package's.
"""

from __future__ import annotations

import ast
import re
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SNAPSHOT = yaml.safe_load((ROOT / "test" / "data" / "rosdep_snapshot.yaml").read_text(encoding="utf-8"))
DEPENDENCY_TAGS = ("depend", "build_depend", "build_export_depend", "buildtool_depend", "buildtool_export_depend",
                   "exec_depend", "test_depend", "doc_depend")
RUNTIME_TAGS = ("depend", "exec_depend")
SOURCES = ("rosdep/base.yaml", "rosdep/python.yaml", "jazzy/distribution.yaml")
FIRST_PARTY = {"kp_promp", "sim_bridge", "msg_schemas"}
RUNTIME_DIRS = ("kp_promp", "sim_bridge", "launch")

#: Third-party top-level module -> its rosdep key. ROS packages (rclpy, launch, ``*_msgs``, ...)
#: are their own key; :func:`key_of` adds them by name.
MODULE_KEYS = {
    "numpy": "python3-numpy",
    "scipy": "python3-scipy",
    "jsonschema": "python3-jsonschema",
    "yaml": "python3-yaml",
    "matplotlib": "python3-matplotlib",
    "PIL": "python3-pil",
    "sklearn": "python3-sklearn",
    "numba": "python3-numba",  # the compiled fusion kernels (kp_promp/kernels.py)
    "pinocchio": "pinocchio",  # the ROS package (ros-jazzy-pinocchio), built with its Python bindings
    "mujoco": "python3-mujoco-pip",  # pip: mujoco
    "glfw": "python3-mujoco-pip",  # the mujoco wheel requires glfw (only sim_bridge --viewer imports it)
    "pytest": "python3-pytest",
    "mcap_ros2": "mcap-ros2-support",  # pip: mcap-ros2-support (the tests' independent bag decoder)
    "websockets": "python3-websockets",  # test/test_viewer.py's Foxglove WebSocket client
}
#: Third-party top-level module -> its pip package, for modules without a rosdep key
#: (the snapshot's ``not_in_rosdep`` says which keys were looked up).
NOT_IN_ROSDEP = {
    "mcap": "mcap",
    "threadpoolctl": "threadpoolctl",
    "movement_primitives": "movement_primitives",
    "foxglove": "foxglove-sdk",  # the live view's server (kp_promp/ros/viewer.py)
}
#: Keys declared for what no import shows: key -> (file, a regular expression found in it).
USED_WITHOUT_IMPORT = {
    "python3-setuptools": ("setup.py", r"from setuptools import"),
    "python3-pytest-timeout": ("setup.cfg", r"\[tool:pytest\][^\[]*\ntimeout = "),
    "python3-pytest-xdist": ("Makefile", r"pytest .*-n \$\(WORKERS\)"),
    "python3-flake8": ("test/test_packaging.py", r'"-m", "flake8"'),
    "python3-colcon-common-extensions": ("test/test_packaging.py", r'"colcon"'),
    "trajectory_msgs": ("tools/gen_msg_schemas.py", r'"trajectory_msgs/msg/JointTrajectory"'),
    "visualization_msgs": ("tools/gen_msg_schemas.py", r'"visualization_msgs/msg/MarkerArray"'),
}
#: Installed with pip but not imported: the mcap wheel's compressions, the URDF data wheel.
PIP_WITHOUT_IMPORT = {"zstandard", "lz4", "example-robot-data"}


def dependencies() -> dict[str, set[str]]:
    """package.xml: key -> the tags that declare it."""
    found: dict[str, set[str]] = {}
    for element in ElementTree.parse(ROOT / "package.xml").getroot():
        if element.tag in DEPENDENCY_TAGS:
            found.setdefault(element.text.strip(), set()).add(element.tag)
    return found


def is_ros_package(module: str) -> bool:
    return module in ("rclpy", "launch", "launch_ros", "ament_index_python") or module.endswith(
        ("_msgs", "_srvs", "_interfaces"))


def key_of(module: str) -> str | None:
    """The rosdep key of a third-party top-level module, None for one without a key."""
    if module in MODULE_KEYS:
        return MODULE_KEYS[module]
    if is_ros_package(module):
        return module
    if module in NOT_IN_ROSDEP:
        return None
    raise KeyError(module)


def third_party_imports(directory: str) -> dict[str, set[str]]:
    """Top-level third-party modules imported anywhere in ``directory``'s Python files -> the files."""
    local = {path.stem for path in (ROOT / directory).glob("*.py")} if directory == "test" else set()
    found: dict[str, set[str]] = {}
    for path in sorted((ROOT / directory).rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
            if isinstance(node, ast.Import):
                modules = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                modules = [node.module]
            else:
                continue
            for module in modules:
                top = module.split(".")[0]
                if top not in sys.stdlib_module_names and top not in FIRST_PARTY and top not in local:
                    found.setdefault(top, set()).add(str(path.relative_to(ROOT)))
    return found


def noble_packages(rule) -> list[str]:
    if not isinstance(rule, dict):
        return []
    return [package for installer in ("apt", "pip") for package in rule.get(installer) or []]


def test_snapshot_says_where_it_comes_from():
    origin = SNAPSHOT["rosdistro"]
    assert origin["repository"] == "ros/rosdistro"
    assert re.fullmatch(r"[0-9a-f]{40}", origin["commit"]), origin
    assert (SNAPSHOT["ros_distro"], SNAPSHOT["os"], SNAPSHOT["os_version"]) == ("jazzy", "ubuntu", "noble")
    for key, entry in SNAPSHOT["keys"].items():
        assert entry["source"] in SOURCES, key
        if entry["source"] == "jazzy/distribution.yaml":  # a ROS package: its deb
            assert entry["ubuntu_noble"] == {"apt": ["ros-jazzy-" + key.replace("_", "-")]}, key
            assert entry["repository"] and re.fullmatch(r"[\w.]+-\d+", entry["release_version"]), key


@pytest.mark.parametrize("key", sorted(dependencies()))
def test_every_key_of_package_xml_resolves_on_noble(key):
    entry = SNAPSHOT["keys"].get(key)
    assert entry is not None, (f"{key} is not in test/data/rosdep_snapshot.yaml: check that it is a rosdep key "
                               "(rosdistro's rosdep/*.yaml, or a package of jazzy/distribution.yaml) and add its entry")
    assert noble_packages(entry.get("ubuntu_noble")), f"{key} has no rule for ubuntu noble: rosdep cannot install it"


def test_snapshot_holds_exactly_the_keys_of_package_xml():
    snapshot, declared = set(SNAPSHOT["keys"]), set(dependencies())
    assert not declared - snapshot, f"package.xml keys without a snapshot entry: {sorted(declared - snapshot)}"
    assert not snapshot - declared, f"snapshot entries package.xml no longer uses: {sorted(snapshot - declared)}"


def test_packages_without_a_key_are_not_declared():
    declared = dependencies()
    for package, entry in SNAPSHOT["not_in_rosdep"].items():
        assert entry["pip"] == package and entry["needed_for"], package
        looked_up = set(entry["keys_looked_up"])
        assert not looked_up & set(declared), f"package.xml declares {looked_up & set(declared)}, not rosdep keys"
        assert not looked_up & set(SNAPSHOT["keys"]), package
    assert set(SNAPSHOT["not_in_rosdep"]) == set(NOT_IN_ROSDEP.values()) | PIP_WITHOUT_IMPORT
    pinned = {re.split(r"[<>=\[ ;]", line.strip())[0].lower().replace("_", "-")
              for line in (ROOT / "requirements" / "requirements.in").read_text().splitlines()
              if line.strip() and not line.startswith("#")}
    missing = [p for p in SNAPSHOT["not_in_rosdep"] if p.lower().replace("_", "-") not in pinned]
    assert not missing, f"pip-only packages missing from requirements/requirements.in: {missing}"


@pytest.mark.parametrize("directory", [*RUNTIME_DIRS, "test"])
def test_every_third_party_import_has_its_dependency(directory):
    declared = dependencies()
    allowed = RUNTIME_TAGS if directory in RUNTIME_DIRS else (*RUNTIME_TAGS, "test_depend")
    problems = []
    for module, files in sorted(third_party_imports(directory).items()):
        try:
            key = key_of(module)
        except KeyError:
            problems.append(f"{module} ({sorted(files)[0]}): no rosdep key known; add it to MODULE_KEYS or, "
                            "without a key, to NOT_IN_ROSDEP and the snapshot's not_in_rosdep")
            continue
        if key is None:
            if NOT_IN_ROSDEP[module] not in SNAPSHOT["not_in_rosdep"]:
                problems.append(f"{module}: listed as not in rosdep but not in the snapshot's not_in_rosdep")
        elif not declared.get(key, set()) & set(allowed):
            problems.append(f"{module} ({sorted(files)[0]}) needs <{allowed[-1]}>{key}</{allowed[-1]}>")
    assert not problems, "\n".join(problems)


def test_every_declared_key_is_used():
    keys = {}
    for directory in (*RUNTIME_DIRS, "test"):
        for module in third_party_imports(directory):
            try:
                key = key_of(module)
            except KeyError:  # test_every_third_party_import_has_its_dependency reports it
                continue
            if key is not None:
                keys.setdefault(key, set()).add(directory)
    unused = []
    for key, tags in dependencies().items():
        if key in USED_WITHOUT_IMPORT:
            path, evidence = USED_WITHOUT_IMPORT[key]
            assert re.search(evidence, (ROOT / path).read_text(encoding="utf-8")), (key, path, evidence)
        elif key not in keys:
            unused.append(key)
        elif tags & set(RUNTIME_TAGS):
            assert keys[key] & set(RUNTIME_DIRS), f"{key} is a run-time dependency, but only the tests import it"
    assert not unused, f"package.xml declares keys nothing uses: {unused}"


def test_launch_file_dependencies_are_declared():
    """launch/kp_promp.launch.py runs under ``ros2 launch``: its imports are run-time keys."""
    imported = set(third_party_imports("launch"))
    assert imported == {"launch", "launch_ros", "ament_index_python"}
    assert all(dependencies().get(module, set()) & set(RUNTIME_TAGS) for module in imported)
