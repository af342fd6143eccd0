"""Packaging: package.xml, colcon build into a temporary workspace, core import rules, flake8."""

import ast
import configparser
import json
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYTHON_DIRS = ("kp_promp", "sim_bridge", "msg_schemas", "test", "benchmarks", "tools")
#: The layers above the core: the nodes, the sim and what they run on (a module is one of
#: these when its dotted name is one of them or lies inside one) ...
CORE_FORBIDDEN = ("kp_promp.ros", "sim_bridge", "rclpy", "mujoco")
#: ... and every ROS package, by the shape of its top-level name.
ROS_PREFIXES = ("rcl", "rosidl", "rosbag2", "launch_ros", "ament_", "tf2_")
ROS_SUFFIXES = ("_msgs", "_srvs", "_interfaces")
#: Calls that import (or find) the module their first argument names.
IMPORT_CALLS = ("import_module", "__import__", "find_spec", "resolve_name", "run_module")
#: A string that reads as a module path: ``a.b.c``, ``a.b.`` (an f-string's head) or ``a.b:attr``.
MODULE_PATH = re.compile(r"(?P<module>[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)*)\.?(?::[A-Za-z_][\w.]*)?")


def package_xml():
    return ElementTree.parse(ROOT / "package.xml").getroot()


def entry_point_groups() -> dict[str, dict[str, str]]:
    """setup.py's ``entry_points``: group -> {name: "module:function"}."""
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.keyword) and node.arg == "entry_points":
            groups = ast.literal_eval(node.value)
            return {group: dict(map(str.strip, entry.split("=")) for entry in entries)
                    for group, entries in groups.items()}
    raise AssertionError("no entry_points in setup.py")


def console_scripts():
    return list(entry_point_groups()["console_scripts"])


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
    return names


def test_package_xml_is_format_3_ament_python():
    root = package_xml()
    assert root.tag == "package" and root.get("format") == "3"
    assert root.findtext("name") == "kp_promp"
    assert root.find("export/build_type").text == "ament_python"
    assert (ROOT / "resource" / "kp_promp").is_file()
    config = configparser.ConfigParser()
    config.read(ROOT / "setup.cfg")
    assert config["install"]["install_scripts"] == "$base/lib/kp_promp"


def test_package_xml_declares_every_ros_interface_the_code_imports():
    declared = {e.text for e in package_xml() if e.tag in ("exec_depend", "depend")}
    used = set()
    for directory in ("kp_promp", "sim_bridge"):
        for path in (ROOT / directory).rglob("*.py"):
            for module in imported_modules(path):
                top = module.split(".")[0]
                if top == "rclpy" or top.endswith(("_msgs", "_srvs", "_interfaces")) or top == "rosidl_runtime_py":
                    used.add(top)
    missing = used - declared
    assert not missing, f"package.xml lacks exec_depend on {sorted(missing)}"


def forbidden_to_the_core(module: str) -> bool:
    top = module.split(".")[0]
    return (any(module == name or module.startswith(name + ".") for name in CORE_FORBIDDEN)
            or top.startswith(ROS_PREFIXES) or top.endswith(ROS_SUFFIXES))


def _absolute(node: ast.ImportFrom, package: str) -> str | None:
    if node.level == 0:
        return node.module
    parts = package.split(".")
    if node.level > len(parts):
        return None  # beyond the top-level package: Python refuses it
    return ".".join(parts[:len(parts) - node.level + 1] + ([node.module] if node.module else []))


def layering_violations(source: str, package: str = "kp_promp") -> list[str]:
    """Every way ``source``, a module of ``package``, names a module forbidden to the core.

    See :func:`test_core_imports_neither_ros_nor_the_sim` for the rule; one line per finding,
    ``line N: ...``.
    """
    found = []
    reported = set()  # string constants already reported as an import call's argument

    def report(node: ast.AST, what: str) -> None:
        found.append(f"line {node.lineno}: {what}")

    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if forbidden_to_the_core(alias.name):
                    report(node, f"import {alias.name}")
        elif isinstance(node, ast.ImportFrom):
            base = _absolute(node, package)
            if base is not None:
                targets = [base] + [f"{base}.{alias.name}" for alias in node.names if alias.name != "*"]
                bad = [t for t in targets if forbidden_to_the_core(t)]
                if bad:
                    report(node, f"from {'.' * node.level}{node.module or ''} import ... reaches {bad[0]}")
        elif isinstance(node, ast.Call):
            function = node.func.id if isinstance(node.func, ast.Name) else getattr(node.func, "attr", None)
            if function in IMPORT_CALLS:
                argument = node.args[0] if node.args else next(
                    (k.value for k in node.keywords if k.arg in ("name", "mod_name")), None)
                if isinstance(argument, ast.Constant) and isinstance(argument.value, str):
                    name = argument.value.partition(":")[0]
                    if name.startswith("."):  # relative to the package argument, or to this package
                        anchor = node.args[1] if len(node.args) > 1 else next(
                            (k.value for k in node.keywords if k.arg == "package"), None)
                        anchor = anchor.value if isinstance(anchor, ast.Constant) else package
                        name = f"{anchor}.{name.lstrip('.')}"
                    if forbidden_to_the_core(name):
                        report(node, f"{function}({argument.value!r})")
                        reported.add(id(argument))
                else:
                    report(node, f"{function}() of a computed module name")
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in reported:
            path = MODULE_PATH.fullmatch(node.value)
            if path and forbidden_to_the_core(path["module"]):
                report(node, f"string {node.value!r} names {path['module']}")
    return sorted(found, key=lambda line: int(line.split()[1].rstrip(":")))


def test_core_imports_neither_ros_nor_the_sim():
    """The core (``kp_promp/*.py``) reaches neither the nodes, the sim nor ROS, by any route.

    Forbidden to the core: the modules ``kp_promp.ros``, ``sim_bridge``, ``rclpy``, ``mujoco``
    and anything inside them, and every top-level package whose name starts with ``rcl``,
    ``rosidl``, ``rosbag2``, ``launch_ros``, ``ament_``, ``tf2_`` or ends with ``_msgs``,
    ``_srvs``, ``_interfaces`` (ROS packages). A core module's source must not contain:

    - an ``import`` or ``from ... import`` of a forbidden module, anywhere in the file (module
      level, functions, classes, ``if TYPE_CHECKING:``, ``try:``); relative imports are
      resolved, and ``from kp_promp import ros`` counts as importing ``kp_promp.ros``;
    - a call of ``import_module``, ``__import__``, ``find_spec``, ``resolve_name`` or
      ``run_module`` (by whatever module or attribute it is reached) whose module argument is
      a string naming a forbidden module (relative names resolved), or is not a string
      literal at all: a computed name is refused outright, since no check could tell what it
      names;
    - any string constant that reads as a module path (``a.b``, ``a.b:attr``, or the head
      ``a.b.`` of an f-string) of a forbidden module, wherever it is used: in a registry,
      ``sys.modules[...]``, an annotation. Prose that mentions such a module is no path and
      passes.

    The one way up is the entry-point group of the applications (``kp-promp bringup`` and
    ``study``, see kp_promp/cli.py): setup.py names their modules, the core only the group.
    Beyond the source: importing every core module and building the CLI's parser (which lists
    the applications) loads no forbidden module. Not seen by the source check: an import
    function called under another name (``load = importlib.import_module``) and code run from
    a string (``exec``).
    """
    offenders = {path.name: found for path in sorted((ROOT / "kp_promp").glob("*.py"))
                 if (found := layering_violations(path.read_text()))}
    assert not offenders
    code = ("import importlib, json, pkgutil, sys, kp_promp\n"
            "for module in pkgutil.iter_modules(kp_promp.__path__):\n"
            "    if not module.ispkg:\n"
            "        importlib.import_module('kp_promp.' + module.name)\n"
            "from kp_promp import cli\n"
            "cli.build_parser(cli.applications())\n"
            "print(json.dumps(sorted(sys.modules)))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    loaded = json.loads(out.stdout)
    assert "kp_promp.cli" in loaded and "kp_promp.timing" in loaded
    assert [m for m in loaded if forbidden_to_the_core(m)] == []


def test_the_package_imports_its_public_api_on_first_use():
    """A node module does not load the learning (kp_promp.model, scipy.optimize) through the package's
    re-exports; every name of ``kp_promp.__all__`` still resolves, to the module that defines it."""
    code = ("import json, sys\n"
            "import kp_promp.ros.recorder\n"
            "loaded = sorted(sys.modules)\n"
            "from kp_promp import *\n"
            "import kp_promp\n"
            "homes = {name: getattr(kp_promp, name).__module__ for name in kp_promp.__all__}\n"
            "print(json.dumps([loaded, homes, learn.__module__, hasattr(kp_promp, 'no_such_name')]))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    loaded, homes, star, unknown = json.loads(out.stdout)
    assert "kp_promp.ros.recorder" in loaded
    assert [m for m in ("kp_promp.model", "kp_promp.timing", "scipy.optimize", "scipy.linalg") if m in loaded] == []
    assert len(homes) == 18 and homes["learn"] == star == "kp_promp.model" and homes["Pose"] == "kp_promp.transforms"
    assert all(home.startswith("kp_promp.") for home in homes.values()) and not unknown


CLEAN_CORE_MODULE = '''"""Uses kp_promp.timing; the nodes (kp_promp.ros) and sim_bridge are not needed."""
import importlib
import json
from importlib.metadata import entry_points

from kp_promp import timing
from kp_promp.model import KPModel
from .documents import read_json

MESSAGE = "run it on the sim_bridge node"


def plugins():
    importlib.import_module("json")
    return entry_points(group="kp_promp.applications"), "rclpy is not imported", json, timing, KPModel, read_json
'''

#: One module per route of reaching a forbidden module, and what the finding must name.
VIOLATIONS = {
    "top-level import": ("import rclpy\n", "import rclpy"),
    "import of a submodule": ("import kp_promp.ros.bringup as bringup\n", "kp_promp.ros.bringup"),
    "from-import": ("from sim_bridge.study import main\n", "sim_bridge.study"),
    "subpackage from its parent": ("from kp_promp import ros\n", "kp_promp.ros"),
    "relative from-import": ("from .ros.bringup import main\n", "kp_promp.ros.bringup"),
    "relative subpackage": ("from . import ros\n", "kp_promp.ros"),
    "import in a function": ("def f():\n    import mujoco\n    return mujoco\n", "import mujoco"),
    "import in a method under a condition": (
        "class A:\n    def f(self):\n        if self:\n            from geometry_msgs.msg import Pose\n",
        "geometry_msgs.msg"),
    "type-checking import": ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    import rclpy.node\n",
                             "rclpy.node"),
    "importlib.import_module by name": (
        "import importlib\n\n\ndef f():\n    return importlib.import_module('kp_promp.ros.bringup')\n",
        "import_module('kp_promp.ros.bringup')"),
    "import_module imported from importlib": (
        "from importlib import import_module\nimport_module(name='sim_bridge')\n", "import_module('sim_bridge')"),
    "import_module relative to the package": (
        "import importlib\nimportlib.import_module('.ros.bringup', 'kp_promp')\n", "import_module('.ros.bringup')"),
    "__import__ by name": ("def f():\n    return __import__('rclpy')\n", "__import__('rclpy')"),
    "find_spec by name": ("import importlib.util\nimportlib.util.find_spec('mujoco')\n", "find_spec('mujoco')"),
    "import_module of a computed name": (
        "import importlib\nNAMES = {}\nimportlib.import_module(NAMES['study'])\n", "computed module name"),
    "name in a registry": ("APPLICATIONS = {'study': 'sim_bridge.study'}\n", "'sim_bridge.study'"),
    "entry-point target": ("TARGET = 'kp_promp.ros.bringup:main'\n", "names kp_promp.ros.bringup"),
    "head of an f-string": ("def f(name):\n    return f'sim_bridge.{name}'\n", "names sim_bridge"),
    "sys.modules lookup": ("import sys\nnode = sys.modules.get('rclpy')\n", "names rclpy"),
}


@pytest.mark.parametrize("route", VIOLATIONS)
def test_layering_check_flags_every_route(route):
    source, named = VIOLATIONS[route]
    found = layering_violations(source)
    assert found and any(named in line for line in found), found


def test_layering_check_passes_a_clean_module():
    assert layering_violations(CLEAN_CORE_MODULE) == []


def test_layering_check_reports_each_finding_with_its_line():
    source = "import json\n\n\ndef g():\n    import importlib\n    return importlib.import_module('sim_bridge')\n"
    found = layering_violations(source + "\nimport rclpy.node\n")
    assert found == ["line 6: import_module('sim_bridge')", "line 8: import rclpy.node"]


def test_every_application_is_a_console_script_and_installed():
    """Each application ``NAME`` of ``kp-promp NAME`` is also the console script ``kp-promp-NAME`` with
    the same target, and the installed distribution declares the same (else: tools/bootstrap.sh)."""
    from importlib.metadata import entry_points

    from kp_promp.cli import APPLICATION_GROUP
    groups = entry_point_groups()
    declared = groups[APPLICATION_GROUP]
    assert set(declared) >= {"bringup", "study"}
    assert {name: groups["console_scripts"].get(f"kp-promp-{name}") for name in declared} == declared
    installed = {entry.name: entry.value for entry in entry_points(group=APPLICATION_GROUP)}
    assert installed == declared, "the venv's install is stale: run tools/bootstrap.sh"


def test_flake8_clean():
    targets = [d for d in PYTHON_DIRS if (ROOT / d).exists()] + ["setup.py"]
    result = subprocess.run([sys.executable, "-m", "flake8", *targets], capture_output=True, text=True, cwd=ROOT)
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory):
    """``colcon build`` of a copy of the tracked and new files in a temporary workspace."""
    workspace = tmp_path_factory.mktemp("ws")
    source = workspace / "src" / "kp_promp"
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], capture_output=True, text=True,
                           check=True, cwd=ROOT).stdout.split()
    for name in files:
        if (ROOT / name).is_file():
            (source / name).parent.mkdir(parents=True, exist_ok=True)
            (source / name).write_bytes((ROOT / name).read_bytes())
    colcon = Path(sys.executable).parent / "colcon"
    result = subprocess.run([str(colcon), "build", "--base-paths", "src"], capture_output=True, text=True,
                            cwd=workspace, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    return workspace / "install" / "kp_promp"


def test_colcon_installs_every_console_script(colcon_install):
    lib = colcon_install / "lib" / "kp_promp"
    for script in console_scripts():
        assert (lib / script).is_file(), f"{script} missing from {lib}"
    share = colcon_install / "share"
    assert (share / "ament_index" / "resource_index" / "packages" / "kp_promp").is_file()
    assert (share / "kp_promp" / "package.xml").is_file()
    assert sorted(p.name for p in (share / "kp_promp" / "config").glob("*.yaml")) == \
        sorted(p.name for p in (ROOT / "config").glob("*.yaml"))


def test_installed_executable_runs_from_the_install_space(colcon_install, tmp_path):
    site = next((colcon_install / "lib").glob("python3*/site-packages"))
    env = {**os.environ, "PYTHONPATH": str(site)}
    where = subprocess.run([sys.executable, "-c", "import kp_promp, msg_schemas; print(kp_promp.__file__); "
                            "print(msg_schemas.load_schema('demonstration')['title']); "
                            "from kp_promp.cli import applications; "
                            "print(applications()['study'].dist.locate_file('kp_promp'))"],
                           capture_output=True, text=True, env=env, check=True, cwd=tmp_path)
    assert where.stdout.splitlines()[0].startswith(str(site))
    assert where.stdout.splitlines()[1] == "kp_promp demonstration"
    assert where.stdout.splitlines()[2].startswith(str(site))  # the install's entry points, not the venv's
    bringup = subprocess.run([str(colcon_install / "lib" / "kp_promp" / "kp-promp"), "bringup", "--help"],
                             capture_output=True, text=True, env=env, cwd=tmp_path)
    assert bringup.returncode == 0 and bringup.stdout.startswith("usage: kp-promp bringup"), bringup.stderr
    key_positions = tmp_path / "kp.json"
    key_positions.write_text("[[0, 0, 0], [0.3, 0, 0]]")
    result = subprocess.run([str(colcon_install / "lib" / "kp_promp" / "kp-promp"), "timing", str(key_positions),
                             "--v-max", "0.15", "--a-max", "2"], capture_output=True, text=True, env=env,
                            cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert '"total_time": 3.0' in result.stdout
