#!/usr/bin/env python3
"""Generate msg_schemas/<pkg>__msg__<Type>.msg: the ros2msg texts of the types kp_promp records.

Each file holds the full definition rosbag2 stores as MCAP schema data (the type's .msg, then
every dependency once after a line of 80 '=' and ``MSG: pkg/Type``), built from the installed
interface files by :func:`kp_promp.ros.bag.message_definition`. Run after upgrading ROS
packages; ``test/test_mcap_schemas.py`` fails while a committed text is stale.

Two kinds besides the installed messages (:data:`TYPES`):

- :data:`VENDORED`: types with no Python wheel on PyPI (``tf2_msgs``), whose root .msg text is
  copied here verbatim from the upstream repository's Jazzy branch; the full text is built
  exactly as for an installed type (the root put in a temporary install prefix, the dependencies
  from the installed interface files). The bags' ``/tf`` needs it (kp_promp.ros.visualization).
- :data:`SERVICES`: the request and response of an installed .srv, split at its ``---`` line as
  Foxglove's bridge does, as ``pkg/srv/Name_Request`` and ``pkg/srv/Name_Response`` (the schemas
  the viewer advertises for its Foxglove services, kp_promp.ros.viewer).

Usage: ``.venv/bin/python tools/gen_msg_schemas.py [--check]``
"""

from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path

import msg_schemas
from kp_promp.ros.bag import message_definition

# our interface types (docs/design.md, "ROS interface"), then types commonly recorded alongside them
TYPES = (
    "sensor_msgs/msg/JointState",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/PoseArray",
    "geometry_msgs/msg/WrenchStamped",
    "std_msgs/msg/Float64MultiArray",
    "std_msgs/msg/String",
    "nav_msgs/msg/Path",
    "rosgraph_msgs/msg/Clock",
    "std_msgs/msg/Bool",
    "geometry_msgs/msg/TransformStamped",
    "trajectory_msgs/msg/JointTrajectory",
    "rcl_interfaces/msg/Log",
    "rcl_interfaces/msg/ParameterEvent",
    "visualization_msgs/msg/MarkerArray",
    "geometry_msgs/msg/Vector3Stamped",
)

#: Types without a Python wheel: their root .msg text, verbatim from upstream (see the module docstring).
VENDORED = {
    # github.com/ros2/geometry2, branch jazzy, tf2_msgs/msg/TFMessage.msg (git blob fda1e4d0985406667d26b7b36cbbedc9)
    "tf2_msgs/msg/TFMessage": "geometry_msgs/TransformStamped[] transforms\n",
}

#: Services whose request and response texts the viewer advertises.
SERVICES = ("std_srvs/srv/Trigger",)

OUT = Path(msg_schemas.__file__).parent


@contextmanager
def _overlay(files: dict[str, str]):
    """An install prefix searched first, holding ``files`` (``pkg/ns/Type`` -> .msg text) as ament lays them out."""
    with tempfile.TemporaryDirectory() as directory:
        prefix = Path(directory)
        index = prefix / "share" / "ament_index" / "resource_index" / "packages"
        index.mkdir(parents=True)
        for type_name, text in files.items():
            package, namespace, name = type_name.split("/")
            (index / package).write_text("")
            (prefix / "share" / package / namespace).mkdir(parents=True, exist_ok=True)
            (prefix / "share" / package / namespace / f"{name}.msg").write_bytes(text.encode("utf-8"))
        before = os.environ.get("AMENT_PREFIX_PATH")
        os.environ["AMENT_PREFIX_PATH"] = os.pathsep.join([str(prefix)] + ([before] if before else []))
        try:
            yield
        finally:
            if before is None:
                del os.environ["AMENT_PREFIX_PATH"]
            else:
                os.environ["AMENT_PREFIX_PATH"] = before


def _installed_srv(type_name: str) -> str:
    """The installed .srv text of ``pkg/srv/Name`` (the share folder of the prefix that has the package)."""
    package, _, name = type_name.split("/")
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p] + [Path(sys.prefix)]
    for prefix in prefixes:
        if (prefix / "share" / "ament_index" / "resource_index" / "packages" / package).is_file():
            return (prefix / "share" / package / "srv" / f"{name}.srv").read_bytes().decode("utf-8")
    raise SystemExit(f"{type_name}: package {package} is not installed")


def service_parts(type_name: str) -> dict[str, str]:
    """``pkg/srv/Name_Request`` and ``_Response`` -> their .msg texts, split at the ``---`` line."""
    request, response = re.split(r"^---\s*$\n?", _installed_srv(type_name), maxsplit=1, flags=re.MULTILINE)
    return {f"{type_name}_Request": request, f"{type_name}_Response": response}


def _checked(type_name: str) -> str:
    definition = message_definition(type_name)
    if definition.encoding != "ros2msg":
        raise SystemExit(f"{type_name}: no installed .msg definition (got {definition.encoding})")
    return definition.text


def expected_texts() -> dict[str, str]:
    """File name -> the ros2msg text built from the installed interface files (and the vendored roots)."""
    texts = {msg_schemas.ros2msg_file_name(type_name): _checked(type_name) for type_name in TYPES}
    parts = {name: text for service in SERVICES for name, text in service_parts(service).items()}
    for files in (VENDORED, parts):
        with _overlay(files):
            texts.update({msg_schemas.ros2msg_file_name(type_name): _checked(type_name) for type_name in files})
    return texts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="only report stale or missing files (exit 1)")
    args = parser.parse_args(argv)
    stale = []
    expected = expected_texts()
    for name, text in expected.items():
        path = OUT / name
        if path.is_file() and path.read_bytes() == text.encode("utf-8"):
            continue
        stale.append(name)
        if not args.check:
            path.write_bytes(text.encode("utf-8"))
    verb = "stale" if args.check else "written"
    print(f"{len(stale)} of {len(expected)} schema files {verb}" + (f": {', '.join(stale)}" if stale else ""))
    return 1 if args.check and stale else 0


if __name__ == "__main__":
    sys.exit(main())
