"""Packaging: package.xml, colcon build into a temporary workspace, core import rules, flake8."""

import ast
import configparser
import os
import subprocess
import sys
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PYTHON_DIRS = ("kp_promp", "sim_bridge", "msg_schemas", "test", "benchmarks", "tools")
CORE_FORBIDDEN = ("rclpy", "mujoco", "sim_bridge", "kp_promp.ros")


def package_xml():
    return ElementTree.parse(ROOT / "package.xml").getroot()


def console_scripts():
    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == "console_scripts":
                    return [entry.value.split("=")[0].strip() for entry in value.elts]
    raise AssertionError("no console_scripts in setup.py")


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


def test_core_imports_neither_ros_nor_the_sim():
    """The core modules (kp_promp/*.py) import no rclpy, mujoco, sim_bridge or nodes."""
    offenders = {}
    for path in (ROOT / "kp_promp").glob("*.py"):
        bad = {m for m in imported_modules(path) if m.split(".")[0] in CORE_FORBIDDEN or m.startswith("kp_promp.ros")}
        if bad:
            offenders[path.name] = sorted(bad)
    assert not offenders
    # and importing the public API really loads none of them
    code = ("import sys, kp_promp, kp_promp.cli; "
            f"print(sorted(m for m in sys.modules if m.split('.')[0] in {CORE_FORBIDDEN!r}))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, cwd=ROOT)
    assert out.stdout.strip() == "[]"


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
                            "print(msg_schemas.load_schema('demonstration')['title'])"],
                           capture_output=True, text=True, env=env, check=True, cwd=tmp_path)
    assert where.stdout.splitlines()[0].startswith(str(site))
    assert where.stdout.splitlines()[1] == "kp_promp demonstration"
    key_positions = tmp_path / "kp.json"
    key_positions.write_text("[[0, 0, 0], [0.3, 0, 0]]")
    result = subprocess.run([str(colcon_install / "lib" / "kp_promp" / "kp-promp"), "timing", str(key_positions),
                             "--v-max", "0.15", "--a-max", "2"], capture_output=True, text=True, env=env,
                            cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert '"total_time": 3.0' in result.stdout
