"""``kp-promp bringup``: the sim and the nodes as processes, without ``ros2 launch``.

Starts ``sim_bridge``, ``kp_recorder``, ``kp_learner`` and ``kp_controller`` (with
``--record`` an ``mcap_recorder``, with ``--viewer`` ``kp_viewer``, the live view for Foxglove on
``ws://127.0.0.1:8765``, ``--viewer-port``; ``--mujoco-viewer`` opens MuJoCo's own viewer on the sim,
see sim_bridge; both draw the objects of the scenario's task, ``scene``, :func:`scene_of`, or of
``--scene``), each with its YAML defaults from ``config/`` plus the
overrides given here, prefixes their output with their name, and stops them all on
SIGINT/SIGTERM or when one of them dies. ``launch/kp_promp.launch.py`` starts the same
set on a full ROS 2 install, with the same parameters and remappings.

Time: every node but the sim runs with ``use_sim_time:=true`` and follows the ``/clock`` the
sim publishes. The sim is that clock and keeps ``use_sim_time:=false``: its own timers run on
the wall clock (a lockstep sim waiting for commands publishes no new ``/clock``; timers on
that clock would never fire).

``--namespace NS`` starts every node in ``/NS`` (``--ros-args -r __ns:=/NS``): node names,
``~/`` names and the names a node gives relative move there; absolute names (``/clock``
always, and the interface names a node spells absolute) stay. The set's own links follow it:
the controller subscribes to ``model_topic:=kp_learner/model`` (relative: the learner beside
it) and the learner's ``/kp_recorder/events`` is remapped to the relative
``kp_recorder/events``; in the root namespace both are the usual absolute names.

The executables are looked up next to the running script (``.venv/bin`` or a colcon
install's ``lib/kp_promp``), then on ``PATH``. Children inherit the environment whole:
the ROS wheels re-execute Python with their library path.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Sequence

__all__ = ["NodeSpec", "SCENE_NAMES", "Supervisor", "bringup_specs", "config_file", "find_executable", "main",
           "ros_namespace", "scene_of"]


def find_executable(name: str) -> str:
    """The console script ``name`` next to this one, or on PATH."""
    for directory in (Path(sys.argv[0]).resolve().parent, Path(sys.executable).parent):
        candidate = directory / name
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return str(candidate)
    found = shutil.which(name)
    if found is None:
        raise FileNotFoundError(f"executable {name!r} not found next to {sys.argv[0]} or on PATH")
    return found


def config_file(name: str) -> Path | None:
    """``config/<name>.yaml`` of the source tree or of the installed share folder."""
    here = Path(__file__).resolve()
    candidates = [here.parents[2] / "config" / f"{name}.yaml"]
    candidates += [Path(prefix) / "share" / "kp_promp" / "config" / f"{name}.yaml"
                   for prefix in (sys.prefix, *os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep)) if prefix]
    return next((c for c in candidates if c.is_file()), None)


#: A ROS namespace without its leading slash: tokens of letters, digits and underscores, not
#: starting with a digit, joined by single slashes (the rules of ``rclpy.validate_namespace``).
_NAMESPACE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(?:/[A-Za-z_][A-Za-z0-9_]*)*")


def ros_namespace(text: str) -> str:
    """``text`` as an absolute ROS namespace (``kp`` and ``/kp/`` give ``/kp``; empty gives ``/``).

    Raises ValueError for anything ROS would refuse, with the reason.
    """
    stripped = text.strip("/")
    if stripped and not _NAMESPACE.fullmatch(stripped):
        raise ValueError(f"invalid ROS namespace {text!r}: use letters, digits and underscores, not starting "
                         "with a digit, separated by single slashes")
    return "/" + stripped


#: The scenes the recorder and the viewer draw (their ``scene`` parameter,
#: kp_promp.ros.visualization.SCENES), named as the sim's tasks.
SCENE_NAMES = ("drill", "peg_in_hole", "plate_pushing")


def scene_of(scenario: str) -> str:
    """The scene of a sim scenario: its task's (sim_bridge/tasks.py, which this module does not import).

    ``peg<n>`` and ``pegtest<n>`` are peg-in-hole's presets, ``plate<n>`` plate pushing's, every other
    name the drill's (test/test_visualization.py checks this against the sim's registry).
    """
    if re.fullmatch(r"peg(test)?\d+", scenario):
        return "peg_in_hole"
    if re.fullmatch(r"plate\d+", scenario):
        return "plate_pushing"
    return "drill"


@dataclass
class NodeSpec:
    """One process: an executable, its parameters (``name:=value``) and extra arguments.

    ``namespace`` (absolute, ``/`` or empty: the root) and ``remappings`` (``{from: to}``)
    become ``--ros-args -r __ns:=...`` and ``-r from:=to``.
    """

    executable: str
    parameters: dict[str, object] = field(default_factory=dict)
    arguments: list[str] = field(default_factory=list)
    namespace: str = ""
    remappings: dict[str, str] = field(default_factory=dict)

    def ros_arguments(self) -> list[str]:
        """What follows ``--ros-args``: namespace, remappings, the YAML defaults, the parameters."""
        arguments = []
        if self.namespace.strip("/"):
            arguments += ["-r", f"__ns:={ros_namespace(self.namespace)}"]
        for source, target in self.remappings.items():
            arguments += ["-r", f"{source}:={target}"]
        defaults = config_file(self.executable)
        if defaults is not None:
            arguments += ["--params-file", str(defaults)]
        for key, value in self.parameters.items():
            text = str(value).lower() if isinstance(value, bool) else str(value)
            arguments += ["-p", f"{key}:={text}"]
        return arguments

    def command(self) -> list[str]:
        return [find_executable(self.executable), *self.arguments, "--ros-args", *self.ros_arguments()]


class Supervisor:
    """Starts processes, forwards their output, stops them together."""

    def __init__(self, output: IO[str] | None = sys.stdout, log_dir: Path | None = None):
        self.output, self.log_dir = output, log_dir
        self.processes: dict[str, subprocess.Popen] = {}
        self._threads: list[threading.Thread] = []

    def start(self, name: str, spec: NodeSpec) -> subprocess.Popen:
        process = subprocess.Popen(spec.command(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                                   env=dict(os.environ), start_new_session=True, bufsize=1)
        self.processes[name] = process
        log = None if self.log_dir is None else open(Path(self.log_dir) / f"{name}.log", "w", encoding="utf-8")
        thread = threading.Thread(target=self._forward, args=(name, process, log), daemon=True)
        thread.start()
        self._threads.append(thread)
        return process

    def _forward(self, name: str, process: subprocess.Popen, log: IO[str] | None) -> None:
        for line in process.stdout:
            if self.output is not None:
                self.output.write(f"[{name}] {line}")
                self.output.flush()
            if log is not None:
                log.write(line)
                log.flush()
        if log is not None:
            log.close()

    def dead(self) -> list[str]:
        """Names of the processes that have exited."""
        return [name for name, p in self.processes.items() if p.poll() is not None]

    def stop(self, name: str | None = None, timeout: float = 10.0) -> dict[str, int]:
        """SIGINT, then SIGKILL after ``timeout``; returns the exit codes."""
        names = list(self.processes) if name is None else [name]
        for n in reversed(names):
            if self.processes[n].poll() is None:
                self.processes[n].send_signal(signal.SIGINT)
        codes = {}
        for n in names:
            process = self.processes[n]
            try:
                codes[n] = process.wait(timeout)
            except subprocess.TimeoutExpired:
                process.kill()
                codes[n] = process.wait(5)
        for thread in self._threads:
            thread.join(1.0)
        return codes

    def __enter__(self) -> Supervisor:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()


def bringup_specs(mode: str = "lockstep", scenario: str = "demo1", seed: int = 0, demo_dir: str = "demos",
                  record: str | None = None, payload_mass: float = 1.0, namespace: str = "",
                  viewer_port: int | None = None, mujoco_viewer: bool = False,
                  scene: str | None = None) -> dict[str, NodeSpec]:
    """The standard set: sim, recorder, learner, controller (a bag recorder, the viewer), in ``namespace``.

    Every node but the sim follows the sim's ``/clock`` (``use_sim_time``); the links between
    the nodes of the set are relative names, so that they hold in any namespace (module docstring).
    The bag recorder and the viewer draw ``scene`` (None: the scenario's, :func:`scene_of`).
    """
    scene = scene_of(scenario) if scene is None else scene
    if scene not in SCENE_NAMES:
        raise ValueError(f"scene must be one of {', '.join(SCENE_NAMES)}, not {scene!r}")
    sim_time = {"use_sim_time": True}
    specs = {
        "sim_bridge": NodeSpec("sim_bridge", {"mode": mode, "scenario": scenario, "seed": seed,
                                              "use_sim_time": False}),  # the clock itself
        "kp_recorder": NodeSpec("kp_recorder", {"demo_dir": demo_dir, **sim_time}),
        "kp_learner": NodeSpec("kp_learner", {"demo_dir": demo_dir, **sim_time},
                               remappings={"/kp_recorder/events": "kp_recorder/events"}),
        "kp_controller": NodeSpec("kp_controller", {"payload_mass": payload_mass, "model_topic": "kp_learner/model",
                                                    **sim_time}),
    }
    if record:
        specs["mcap_recorder"] = NodeSpec("mcap_recorder", {"output": record, "scene": scene, **sim_time})
    if mujoco_viewer:
        specs["sim_bridge"].parameters["viewer"] = True
    if viewer_port is not None:
        specs["kp_viewer"] = NodeSpec("kp_viewer", {"port": viewer_port, "scene": scene, **sim_time})
    for spec in specs.values():
        spec.namespace = namespace
    return specs


def _namespace_argument(text: str) -> str:
    import argparse
    try:
        return ros_namespace(text)
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def main(argv: Sequence[str] | None = None) -> int:
    import argparse
    parser = argparse.ArgumentParser(prog="kp-promp bringup", description=__doc__.splitlines()[0])
    parser.add_argument("--mode", choices=("lockstep", "realtime"), default="realtime")
    parser.add_argument("--scenario", default="demo1")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--demo-dir", default="demos")
    parser.add_argument("--record", help="record every topic to this .mcap file (or folder)")
    parser.add_argument("--namespace", type=_namespace_argument, default="",
                        help="start every node in this ROS namespace (default: the root)")
    parser.add_argument("--viewer", action="store_true",
                        help="also start kp_viewer, the live view for Foxglove (ws://127.0.0.1:PORT)")
    parser.add_argument("--viewer-port", type=int, default=8765, metavar="PORT", help="the viewer's port (8765)")
    parser.add_argument("--scene", choices=SCENE_NAMES,
                        help="the objects the bag and the viewer draw (default: the scenario's task)")
    parser.add_argument("--mujoco-viewer", action="store_true",
                        help="open MuJoCo's passive viewer on the sim (teach by dragging the arm; needs a display)")
    args = parser.parse_args(argv)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with Supervisor() as supervisor:
        specs = bringup_specs(args.mode, args.scenario, args.seed, args.demo_dir, args.record, namespace=args.namespace,
                              viewer_port=args.viewer_port if args.viewer else None, mujoco_viewer=args.mujoco_viewer,
                              scene=args.scene)
        for name, spec in specs.items():
            supervisor.start(name, spec)
        while not stop.is_set():
            dead = supervisor.dead()
            if dead:
                print(f"kp-promp bringup: {', '.join(dead)} exited; stopping the others", file=sys.stderr)
                return 1
            time.sleep(0.2)
    return 0
