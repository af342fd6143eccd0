"""``make demo``: teach, learn and control in the MuJoCo simulation: the drill end to end over ROS 2,
peg-in-hole and plate pushing in-process.

The drill (``--task drill``):

1. Starts the sim (lockstep), the recorder, the learner and the controller as processes.
2. A scripted teacher (``sim_teacher``) teaches demonstrations through the sim's physics by
   the hand, calling the recorder's ``insert_here`` at each key position.
3. The learner learns (``~/learn``) and publishes the model.
4. The controller performs the pick-and-place at a novel drill pose, then the handover with
   the drill being pushed; every run (and the teaching) is recorded to MCAP.
5. Each run is scored from its bag: grasp and place success (from the sim's ground truth),
   duration, acceleration effort e (eq. 11 with the acceleration squared) and maximum
   tracking error; plots and a short render are written.

Every bag also holds the channels Foxglove draws, derived by the recorder from the recorded messages
(:mod:`kp_promp.ros.visualization`): open one in Foxglove with the layout ``docs/foxglove/kp_promp.json``.

One clock: the recorders run with ``log_time:=sim``, so a bag's log times are sim time: a stamped
message's log time is its header stamp, any other's the newest /clock time when the recorder took
it; the sim's clock runs on across its resets (:mod:`sim_bridge.node`), so they
are monotonic over the teaching session's resets too. A run's bag may begin before the sim's reset (the
end of the previous run): a run is its window of stamps from its controller events.

Peg-in-hole and plate pushing (``--task peg_in_hole`` / ``plate_pushing``): taught by the scripted
teachers through the MuJoCo physics, learned from those files, reproduced (shoved peg trials from
unseen starts; a plate session with drags and nudges) with the controller ``kp_controller`` wraps,
lockstep with the real MuJoCo scene, recorded and rendered, all in one process
(:mod:`sim_bridge.task_demo`, which says why not over ROS). With the drill it runs as a process of
its own beside the drill's nodes, at the same time (the two share the 2 cores; a decision for the
demo's wall time; its output goes to ``logs/task_demo.log``).

Outputs in ``out/demo/`` (replaced on each run): ``summary.json`` (a list of runs: the drill's with
``scenario``, ``grasp_success``, ``place_success``, ``duration_s``, ``effort``,
``max_tracking_error_m``, ``mcap``; then ``peg_in_hole`` with ``trials``, ``inserted``,
``obstacle_contacts``, ``max_insertion_error_m``, ``per_trial``, and ``plate_pushing`` with
``disturbances``, ``recovered``, ``final_distance_m``, ``per_disturbance``, see
:class:`sim_bridge.task_demo.PegDemoResult` and :class:`~sim_bridge.task_demo.PlateDemoResult`),
``model.json`` and ``model_<task>.json``, ``demos/`` (the drill's; ``demos/<task>/``), ``bags/``,
``logs/``, ``plots/`` and ``render/``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from std_msgs.msg import String
from std_srvs.srv import Trigger

from kp_promp.evaluation import acceleration_effort, score_pick_and_place, tracking_error
from kp_promp.robot import PandaModel
from kp_promp.ros.bag import read_messages
from kp_promp.ros.bringup import NodeSpec, Supervisor
from kp_promp.ros.client import RosClient
from kp_promp.ros.common import LATCHED, RELIABLE, arm_state, pose_from_msg, stamp_seconds

__all__ = ["TASKS", "RunResult", "analyse_run", "main", "run_demo", "run_events"]

ESSENTIAL = ("sim_bridge", "kp_recorder", "kp_learner", "kp_controller")
#: What ``--task`` chooses from; the last two run in-process (:mod:`sim_bridge.task_demo`).
TASKS = ("drill", "peg_in_hole", "plate_pushing")
TEACH_SCENARIOS = tuple(f"demo{k}" for k in range(1, 7))
RUN_SCENARIOS = ("test1", "handover")
RUN_TOPICS = ("/joint_states", "/drill/pose", "/sim/drill/true_pose", "/sim/drill/status",
              "/effort_controller/commands", "/kp_controller/reference", "/kp_controller/phase",
              "/kp_controller/events", "/clock",
              "/kp_learner/model")  # the model: its key positions, mean path and tube among the bag's markers
ANALYSED_TOPICS = ["/joint_states", "/kp_controller/reference", "/sim/drill/status", "/sim/drill/true_pose",
                   "/kp_controller/events"]  # of RUN_TOPICS, what analyse_run reads
TEACH_TOPICS = ("/joint_states", "/drill/pose", "/sim/hand_wrench", "/kp_recorder/events",
                "/kp_recorder/key_positions", "/clock")


@dataclass
class RunResult:
    """One control run, as written to summary.json."""

    scenario: str
    grasp_success: bool
    place_success: bool
    duration_s: float
    effort: float
    max_tracking_error_m: float
    mcap: str


def _log(message: str) -> None:
    print(f"[demo] {message}", flush=True)


class Demo:
    """The processes and the client of one demo session."""

    def __init__(self, out: Path, teach_seed: int, sim_seed: int, components: int):
        self.out = out
        self.supervisor = Supervisor(output=None, log_dir=out / "logs")
        self.teach_seed = teach_seed
        demo_dir = str(out / "demos")
        self.supervisor.start("sim_bridge", NodeSpec("sim_bridge", {"mode": "lockstep", "seed": sim_seed}))
        self.supervisor.start("kp_recorder", NodeSpec("kp_recorder", {"demo_dir": demo_dir}))
        self.supervisor.start("kp_learner", NodeSpec("kp_learner", {"demo_dir": demo_dir, "components": components,
                                                                    "model_path": str(out / "model.json")}))
        self.supervisor.start("kp_controller", NodeSpec("kp_controller", {"payload_mass": 1.0}))
        self.client = RosClient("kp_promp_demo")
        self.models: list[String] = []
        self.events: list[dict] = []
        self.client.node.create_subscription(String, "/kp_learner/model", self.models.append, LATCHED)
        self.client.node.create_subscription(String, "/kp_controller/events",
                                             lambda m: self.events.append(json.loads(m.data)), RELIABLE)
        self.recorder_events: list[dict] = []
        self.client.node.create_subscription(String, "/kp_recorder/events",
                                             lambda m: self.recorder_events.append(json.loads(m.data)), RELIABLE)

    def check_alive(self) -> None:
        dead = [name for name in self.supervisor.dead() if name in ESSENTIAL]
        if dead:
            raise RuntimeError(f"{', '.join(dead)} exited; see {self.out / 'logs'}")

    def record(self, name: str, topics: Sequence[str]):
        """Start an mcap_recorder for ``topics``; returns (process name, bag path)."""
        bag = self.out / "bags" / f"{name}.mcap"
        before = {t: self.client.node.count_subscribers(t) for t in topics}
        self.supervisor.start(f"mcap_{name}", NodeSpec("mcap_recorder", {"output": str(bag), "log_time": "sim"},
                                                       list(topics)))
        # subscribed once every topic that has publishers has one more subscriber
        self.client.spin_until(lambda: all(self.client.node.count_subscribers(t) > before[t] for t in topics
                                           if self.client.node.count_publishers(t)), 30.0)
        return f"mcap_{name}", bag

    def teach(self, scenarios: Sequence[str]) -> None:
        process, bag = self.record("teaching", TEACH_TOPICS)
        teacher = self.supervisor.start("sim_teacher", NodeSpec("sim_teacher", {
            "scenarios": "[" + ",".join(scenarios) + "]", "seed": self.teach_seed}))
        while teacher.poll() is None:
            self.check_alive()
            self.client.spin_for(0.5)
        # the last finish_demo travels to the bag as to this client: once it is here, stop the bag (which
        # then writes what it has received; a bag stopped as the teacher exits could miss that event)
        self.client.spin_until(lambda: sum(e["event"] == "finish_demo" and e["ok"] for e in self.recorder_events)
                               >= len(scenarios), 10.0)
        self.supervisor.stop(process)
        if teacher.returncode != 0:
            raise RuntimeError(f"the scripted teacher failed (exit {teacher.returncode}); see logs/sim_teacher.log")
        _log(f"taught {len(scenarios)} demonstrations -> {self.out / 'demos'} (bag {bag.name})")

    def learn(self) -> None:
        response = self.client.call(Trigger, "/kp_learner/learn", timeout=60.0)
        if not response.success:
            raise RuntimeError(response.message)
        if not self.client.spin_until(lambda: self.models, 20.0):
            raise RuntimeError("no model published on /kp_learner/model")
        _log(f"learned: {response.message}")

    def reset_sim(self, scenario: str) -> None:
        parameter = Parameter(name="scenario", value=ParameterValue(type=ParameterType.PARAMETER_STRING,
                                                                    string_value=scenario))
        result = self.client.call(SetParameters, "/sim_bridge/set_parameters",
                                  SetParameters.Request(parameters=[parameter]))
        if not result.results[0].successful:
            raise RuntimeError(f"sim refused scenario {scenario!r}: {result.results[0].reason}")
        response = self.client.call(Trigger, "/sim_bridge/reset")
        if not response.success:
            raise RuntimeError(f"sim reset failed: {response.message}")

    def control(self, scenario: str, timeout: float) -> Path:
        process, bag = self.record(scenario, RUN_TOPICS)  # first, so the bag holds all the controller sees
        self.reset_sim(scenario)
        count = len(self.events)
        # the controller needs a fresh joint state and a drill pose: the lockstep sim republishes
        response = None
        for _ in range(50):
            response = self.client.call(Trigger, "/kp_controller/start")
            if response.success:
                break
            self.client.spin_for(0.2)
        if not response.success:
            raise RuntimeError(f"controller did not start: {response.message}")
        finished = self.client.spin_until(
            lambda: self.check_alive() or any(e["event"] in ("done", "stopped") for e in self.events[count:]),
            timeout)
        # the bag also takes the safe stop (its ramp to zero and hold) up to its idle event
        self.client.spin_until(lambda: any(e["event"] == "idle" for e in self.events[count:]), 10.0)
        self.supervisor.stop(process)
        if not finished:
            raise RuntimeError(f"{scenario}: the controller did not finish within {timeout:.0f} s")
        return bag

    def close(self) -> None:
        self.client.close()
        self.supervisor.stop()


def analyse_run(scenario: str, bag: Path, robot: PandaModel) -> tuple[RunResult, dict]:
    """Score a run from its bag; returns the result and the series for the plots."""
    joints, references, status, events, heights = [], [], [], [], []
    for topic, message, _ in read_messages(bag, ANALYSED_TOPICS):
        if topic == "/joint_states":
            state = arm_state(message)
            joints.append((state.stamp, robot.forward_kinematics(state.q)[0]))
        elif topic == "/kp_controller/reference":
            p = message.pose.position
            references.append((stamp_seconds(message.header), [p.x, p.y, p.z]))
        elif topic == "/sim/drill/status":
            status.append(json.loads(message.data))
        elif topic == "/sim/drill/true_pose":
            heights.append((stamp_seconds(message.header), message.pose.position.z))
        elif topic == "/kp_controller/events":
            events.append(json.loads(message.data))
    events = run_events(events)
    start = events[0]["stamp"] if events else None
    end = next((e["stamp"] for e in events if e["event"] in ("done", "stopped")), None)
    if start is not None:  # the bag may begin before the sim's reset: the run is from its start on
        references, heights = [r for r in references if r[0] >= start], [h for h in heights if h[0] >= start]
        status = [s for s in status if s["stamp"] >= start]
    t = np.array([s for s, _ in joints])
    ee = np.array([p for _, p in joints])
    keep = (t >= start) & (t <= end) if start is not None and end is not None else np.zeros(len(t), bool)
    if keep.sum() < 10 or not references or not status:
        raise RuntimeError(f"{scenario}: the bag {bag} holds no complete run (started {start}, ended {end}, "
                           f"{keep.sum()} joint states, {len(references)} references, {len(status)} statuses)")
    # a republished (unchanged) state has the same stamp: keep each stamp once
    _, unique = np.unique(t[keep], return_index=True)
    t_run, ee_run = t[keep][unique], ee[keep][unique]
    effort = acceleration_effort(t_run, ee_run, period=0.001)
    t_ref = np.array([s for s, _ in references])
    ref = np.array([p for _, p in references])
    ee_at_ref = np.stack([np.interp(t_ref, t_run, ee_run[:, i]) for i in range(3)], axis=1)
    error, _ = tracking_error(ee_at_ref, ref)
    grasp = next((e["stamp"] for e in events if e["event"] == "gripper" and e["action"] == "close"), None)
    release = next((e["stamp"] for e in events if e["event"] == "gripper" and e["action"] == "open"
                    and grasp is not None and e["stamp"] > grasp), None)
    status_t = np.array([s["stamp"] for s in status])
    height = np.interp(status_t, [h[0] for h in heights], [h[1] for h in heights])
    score = score_pick_and_place(status_t, [s["held"] for s in status], [s["box"] for s in status], height,
                                 grasp, release)
    result = RunResult(scenario, score.grasp, score.place, float(end - start), effort, error, str(bag))
    return result, {"t": t_run - start, "ee": ee_run, "t_ref": t_ref - start, "ref": ref}


def plot_run(result: RunResult, series: dict, path: Path) -> None:
    from kp_promp.plotting import pyplot, save_figure
    plt = pyplot()
    figure, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for i, name in enumerate("xyz"):
        line, = axes[0].plot(series["t"], series["ee"][:, i], label=f"{name} end effector")
        axes[0].plot(series["t_ref"], series["ref"][:, i], "--", color=line.get_color(), label=f"{name} reference")
    axes[0].set_xlabel("t [s]")
    axes[0].set_ylabel("position [m]")
    axes[0].legend(fontsize="small", ncol=2)
    axes[1].plot(series["ee"][:, 0], series["ee"][:, 1], label="end effector")
    axes[1].plot(series["ref"][:, 0], series["ref"][:, 1], "--", label="reference")
    axes[1].set_aspect("equal", adjustable="datalim")
    axes[1].set_xlabel("x [m]")
    axes[1].set_ylabel("y [m]")
    axes[1].legend(fontsize="small")
    figure.suptitle(f"{result.scenario}: grasp {'ok' if result.grasp_success else 'FAILED'}, place "
                    f"{'ok' if result.place_success else 'FAILED'}, e = {result.effort:.3f} m^2/s^3, "
                    f"max error {result.max_tracking_error_m * 1e3:.1f} mm")
    save_figure(figure, path)


def run_events(events: list[dict]) -> list[dict]:
    """The controller events of a bag's run: from its last ``started`` on ([] without one).

    A run's bag may begin with the end of the previous run (the events' latched history) and
    before the sim's reset; the sim's clock runs on across resets, so the run is the window of
    stamps from this start.
    """
    starts = [k for k, e in enumerate(events) if e["event"] == "started"]
    return events[starts[-1]:] if starts else []


def render_run(scenario: str, bag: Path, path: Path, fps: float = 8.0) -> Path | None:
    """A GIF of a run, replayed kinematically from its bag into the scene (None without OSMesa)."""
    from sim_bridge.render import render_replay, rendering_available
    available, why = rendering_available()
    if not available:
        _log(f"no render: {why}")
        return None
    drills, joints, events = [], [], []
    for topic, message, _ in read_messages(bag, ["/joint_states", "/sim/drill/true_pose", "/kp_controller/events"]):
        if topic == "/joint_states":
            joints.append((stamp_seconds(message.header), np.array(message.position)))
        elif topic == "/kp_controller/events":
            events.append(json.loads(message.data))
        else:
            drills.append((stamp_seconds(message.header), pose_from_msg(message.pose)))
    events = run_events(events)
    if not events:
        raise RuntimeError(f"{scenario}: the bag {bag} holds no start of a run")
    start = events[0]["stamp"]  # the run, and its safe stop, from the sim's reset on
    joints, drills = [j for j in joints if j[0] >= start], [d for d in drills if d[0] >= start]
    drill_times = np.array([t for t, _ in drills])

    def samples():
        for t, positions in joints:
            yield t, positions, drills[max(int(np.searchsorted(drill_times, t, side="right")) - 1, 0)][1]

    return render_replay(scenario, samples(), path, fps)


def run_demo(out: Path, teach_scenarios: Sequence[str] = TEACH_SCENARIOS, runs: Sequence[str] = RUN_SCENARIOS,
             teach_seed: int = 0, sim_seed: int = 0, render: bool = True, components: int = 2,
             tasks: Sequence[str] = TASKS) -> list[RunResult]:
    """The whole demo (see the module docstring); returns the drill's scored runs.

    ``components``: mixture components of the learner; the demonstration presets alternate
    the two boxes, so the default six demonstrations need two (eq. 4). ``tasks``: of
    :data:`TASKS`; the peg-in-hole and plate-pushing entries are in ``summary.json``.
    """
    unknown = [t for t in tasks if t not in TASKS]
    if unknown or not tasks:
        raise ValueError(f"tasks: expected some of {', '.join(TASKS)}, got {list(tasks)}")
    if out.exists():
        shutil.rmtree(out)
    for folder in ("demos", "bags", "logs", "plots", "render"):
        (out / folder).mkdir(parents=True)
    started = time.monotonic()
    others = [t for t in tasks if t != "drill"]
    in_process = _start_task_demo(out, others, teach_seed, render) if others else None
    results, drill_time = [], 0.0
    try:
        if "drill" in tasks:
            results = _run_drill(out, teach_scenarios, runs, teach_seed, sim_seed, render, components)
            drill_time = time.monotonic() - started
            _log(f"drill done in {drill_time:.0f} s")
        entries = _finish_task_demo(out, in_process) if in_process is not None else []
    finally:
        if in_process is not None and in_process.poll() is None:  # the drill failed: stop the other tasks too
            in_process.terminate()
            in_process.wait()
    (out / "summary.json").write_text(json.dumps([asdict(r) for r in results] + entries, indent=1) + "\n")
    if results:
        print(f"\n{'run':10s} {'grasp':>6s} {'place':>6s} {'duration':>9s} {'effort e':>9s} {'max error':>10s}")
        for r in results:
            print(f"{r.scenario:10s} {str(r.grasp_success):>6s} {str(r.place_success):>6s} {r.duration_s:8.2f}s "
                  f"{r.effort:9.4f} {r.max_tracking_error_m * 1e3:8.1f}mm")
    for entry in entries:
        if entry["scenario"] == "peg_in_hole":
            print(f"peg_in_hole: {entry['inserted']} of {entry['trials']} trials inserted, "
                  f"{entry['obstacle_contacts']} obstacle contacts, max insertion error "
                  f"{entry['max_insertion_error_m'] * 1e3:.1f} mm ({entry['wall_time_s']:.0f} s)")
        else:
            print(f"plate_pushing: {entry['recovered']} of {entry['disturbances']} disturbances recovered, final "
                  f"distances {', '.join(f'{d * 1e3:.0f}' for d in entry['final_distance_m'])} mm "
                  f"({entry['wall_time_s']:.0f} s)")
    _log(f"done in {time.monotonic() - started:.0f} s; outputs in {out}")
    _log(f"bags in {out / 'bags'}: open one in Foxglove (Open local file), layout docs/foxglove/kp_promp.json")
    return results


def _run_drill(out: Path, teach_scenarios: Sequence[str], runs: Sequence[str], teach_seed: int, sim_seed: int,
               render: bool, components: int) -> list[RunResult]:
    """The drill over ROS: teach, learn, control, then score, plot and render each run."""
    demo = Demo(out, teach_seed, sim_seed, components)
    try:
        demo.teach(teach_scenarios)
        demo.learn()
        duration = json.loads(demo.models[-1].data)
        timeout = 60.0 + 10.0 * sum(duration["timing"]["durations"])
        bags = {scenario: demo.control(scenario, timeout) for scenario in runs}
    finally:
        demo.close()
    robot = PandaModel()
    results = []
    for scenario, bag in bags.items():
        result, series = analyse_run(scenario, bag, robot)
        plot_run(result, series, out / "plots" / f"{scenario}.png")
        results.append(result)
        if render:
            render_run(scenario, bag, out / "render" / f"{scenario}.gif")
    return results


def _start_task_demo(out: Path, tasks: Sequence[str], seed: int, render: bool) -> subprocess.Popen:
    """Start :mod:`sim_bridge.task_demo` for ``tasks`` as a process of its own (output in logs/task_demo.log)."""
    command = [sys.executable, "-m", "sim_bridge.task_demo", "--out", str(out), "--task", *tasks, "--seed", str(seed),
               "--json", str(out / "logs" / "task_demo.json"), *([] if render else ["--no-render"])]
    with open(out / "logs" / "task_demo.log", "wb") as log:
        process = subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT)
    _log(f"{', '.join(tasks)}: running in-process in pid {process.pid} (logs/task_demo.log)")
    return process


def _finish_task_demo(out: Path, process: subprocess.Popen) -> list[dict]:
    """Wait for the task demo; its summary entries."""
    if process.wait() != 0:
        raise RuntimeError(f"the peg-in-hole / plate-pushing demo failed (exit {process.returncode}); see "
                           f"{out / 'logs' / 'task_demo.log'}")
    return json.loads((out / "logs" / "task_demo.json").read_text())


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="kp_promp.ros.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/demo"))
    parser.add_argument("--teach", nargs="+", default=list(TEACH_SCENARIOS), help="scenarios to teach")
    parser.add_argument("--runs", nargs="+", default=list(RUN_SCENARIOS), help="scenarios to control")
    parser.add_argument("--seed", type=int, default=0, help="teaching style and sim seed")
    parser.add_argument("--components", type=int, default=2, help="mixture components of the learner")
    parser.add_argument("--task", choices=(*TASKS, "all"), default="all",
                        help="run one task alone (default: all; the drill over ROS, the others in-process)")
    parser.add_argument("--no-render", action="store_true")
    args = parser.parse_args(argv)
    tasks = TASKS if args.task == "all" else (args.task,)
    from kp_promp.runtime import single_threaded_blas
    _blas = single_threaded_blas()  # noqa: F841
    try:
        run_demo(args.out, args.teach, args.runs, args.seed, args.seed, not args.no_render, args.components, tasks)
    except (RuntimeError, TimeoutError) as error:
        print(f"demo failed: {error}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
