"""The peg-in-hole and plate-pushing parts of ``make demo``: taught, learned and reproduced in-process.

Each task runs end to end as the drill does over ROS, but in one process (a decision, for time):

1. **Teach**: the scripted teacher (:func:`sim_bridge.peg_in_hole.teach`,
   :func:`sim_bridge.plate_pushing.teach`) guides the arm by the hand through the MuJoCo physics;
   each demonstration is written with the package's document writer to ``demos/<task>/demo_00N.json``
   (peg: the start configurations ``peg1``.., plate: the plate positions ``plate1``..).
2. **Learn** from those files (:func:`~sim_bridge.peg_trials.learn_peg_model`,
   :func:`~sim_bridge.plate_trials.learn_plate_model`, not the bundled data), written to ``model_<task>.json``.
3. **Reproduce** with :class:`~kp_promp.skill.SkillController`, the controller ``kp_controller``
   wraps, lockstep with the real MuJoCo scene at 1 kHz: peg-in-hole from unseen starts
   (``pegtest1``..) with two shoves of 20-40 N each (:func:`~sim_bridge.peg_trials.run_trial`);
   plate pushing as one session in repeat mode with scripted drags and nudges of the plate and the
   context fed live from a simulated camera (:func:`~sim_bridge.plate_trials.run_session`).
4. **Record** each task's reproduction to ``bags/<task>.mcap`` (:class:`SceneBag`) and render the
   first trial (peg) or the session (plate) to ``render/<task>.gif``.

Why not over ROS: the lockstep sim over DDS runs at about 0.3x real time here, so the trials would
take several times longer than the few minutes ``make demo`` has; the ROS paths of both skills (the
recorder storing a context, the controller conditioning on ``/plate/pose``, the sim's peg scene) are
tested over DDS in ``test/test_context_nodes.py`` and ``test/test_peg_in_hole.py``.

The bags are written from the observed scene after every physics step, as the sim node publishes
and a recorder with ``log_time:=sim`` records: ``/clock`` and ``/joint_states`` (the sim node's
joint names) every step, stamped and logged at sim time; at 30 Hz (the sim's ``ground_truth_rate``)
``/sim/<task>/status`` (the sim node's JSON) and the task objects' true poses (``/plate/pose``); the
model once at the start (``/kp_learner/model``); the shoves as ``/sim/hand_wrench`` (at each shove's
start and end); ``/kp_demo/events`` (JSON: a trial's start and end, shoves, drags, obstacle
contacts, and at the end each disturbance's outcome); and the channels Foxglove draws
(:class:`kp_promp.ros.visualization.DerivedChannels` with the task's ``scene``: the hole block and
the obstacle, or the plate in its frame). The peg trials share one bag and one clock: each trial's
stamps continue one control period after the previous trial's last, as the sim node's clock runs
on across resets, so log times never go back. The controller's own topics
(``/kp_controller/reference``, its events) are not in these bags: the in-process controller is
inside the trial functions, which report only the scene.

Command line (``make demo`` runs it in a process of its own, beside the drill's nodes)::

    python -m sim_bridge.task_demo --out out/demo [--task peg_in_hole plate_pushing] [--json FILE] [--no-render]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import PoseStamped, WrenchStamped
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from kp_promp.demonstration import Demonstration
from kp_promp.documents import atomic_write_json
from kp_promp.model import KPModel
from kp_promp.robot import BASE_FRAME, JOINT_NAMES
from kp_promp.ros.bag import BagWriter
from kp_promp.ros.common import LATCHED, RELIABLE, pose_to_msg
from kp_promp.ros.visualization import BagSink, DerivedChannels
from kp_promp.transforms import Pose
from sim_bridge.peg_in_hole import HOLE_DEPTH, PEG_DEMO_SCENARIOS, PEG_TEST_SCENARIOS
from sim_bridge.peg_in_hole import teach as teach_peg
from sim_bridge.peg_trials import Shove, TrialResult, draw_shoves, learn_peg_model, run_trial
from sim_bridge.plate_pushing import PLATE_SCENARIO_NAMES
from sim_bridge.plate_pushing import teach as teach_plate
from sim_bridge.plate_trials import Recovery, learn_plate_model, run_session
from sim_bridge.sim import PandaScene
from sim_bridge.tasks import TASKS as TASK_SCENES

__all__ = ["PEG_DEMOS", "PEG_TRIALS", "PLATE_DEMOS", "PLATE_DISTURBANCES", "TASKS", "PegDemoResult",
           "PlateDemoResult", "SceneBag", "insertion_error", "main", "run_peg_in_hole", "run_plate_pushing",
           "run_tasks", "teach_demonstrations"]

TASKS = ("peg_in_hole", "plate_pushing")
PEG_DEMOS = len(PEG_DEMO_SCENARIOS)
#: Unseen starts the demo runs (of the 10 the README's table runs), to keep ``make demo`` short.
PEG_TRIALS = 4
PLATE_DEMOS = len(PLATE_SCENARIO_NAMES)
#: Disturbances of the demo's plate session: two drag-and-nudge pairs.
PLATE_DISTURBANCES = 4
#: Hz (sim time) of the status and pose topics, the sim node's default ``ground_truth_rate``.
TRUTH_RATE = 30.0
_POSE = "geometry_msgs/msg/PoseStamped"
_STRING = "std_msgs/msg/String"


def _log(message: str) -> None:
    print(f"[task_demo] {message}", flush=True)


def _time(ns: int) -> Time:
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return Time(sec=sec, nanosec=nanosec)


class SceneBag:
    """A reproduction's MCAP bag, written from the observed scene (see the module docstring).

    Call :meth:`observe` with the scene after every step; a scene other than the last one starts a
    new run, whose stamps continue one control period after the last written. :meth:`event` adds
    an event at the current time. Use as a context manager (closing writes the summary).

    Parameters
    ----------
    path : Path
        The ``.mcap`` file to write.
    task : str
        ``peg_in_hole`` or ``plate_pushing``: names ``/sim/<task>/status`` and the scene drawn; its
        scene's :attr:`~sim_bridge.sim.PandaScene.task_objects` have their poses on ``/<name>/pose``.
    model : KPModel
        Written once on ``/kp_learner/model`` at the first observed step.
    """

    def __init__(self, path: Path, task: str, model: KPModel):
        self.path = path
        self.writer = BagWriter(path)
        self._status_topic = f"/sim/{task}/status"
        objects = TASK_SCENES[task][1].task_objects
        for topic, type_name, qos in (("/clock", "rosgraph_msgs/msg/Clock", RELIABLE),
                                      ("/joint_states", "sensor_msgs/msg/JointState", RELIABLE),
                                      ("/kp_learner/model", _STRING, LATCHED), ("/kp_demo/events", _STRING, RELIABLE),
                                      (self._status_topic, _STRING, RELIABLE),
                                      ("/sim/hand_wrench", "geometry_msgs/msg/WrenchStamped", RELIABLE),
                                      *((f"/{name}/pose", _POSE, RELIABLE) for name in objects)):
            self.writer.add_topic(topic, type_name, [qos])
        self.derived = DerivedChannels(BagSink(self.writer), frames=(), scene=task)
        self._model = model.to_json()
        self._scene: PandaScene | None = None
        self._offset = 0  # ns added to the scene's time
        self._now: int | None = None  # the last written stamp (ns)
        self._next_truth = 0.0

    def _write(self, topic: str, message, stamp: int) -> None:
        self.writer.write(topic, message, stamp)
        if topic in self.derived.inputs:
            self.derived.on_message(topic, message, stamp)

    def stamp(self, scene_time: float) -> int:
        """The bag's stamp (ns) of the current run's sim time ``scene_time`` (s)."""
        return self._offset + int(round(scene_time * 1e9))

    def observe(self, scene: PandaScene) -> None:
        """Write what the sim node would publish after this step."""
        if scene is not self._scene:
            start = int(round(scene.time * 1e9))
            self._offset = 0 if self._now is None else self._now + int(round(scene.control_period * 1e9)) - start
            self._scene, self._next_truth = scene, scene.time
        now = self.stamp(scene.time)
        if self._now is None:
            self._write("/kp_learner/model", String(data=self._model), now)
        self._now = now
        state = scene.state()
        self._write("/clock", Clock(clock=_time(now)), now)
        message = JointState(name=list(JOINT_NAMES), position=state.position.tolist(),
                             velocity=state.velocity.tolist(), effort=state.effort.tolist())
        message.header.stamp = _time(now)
        self._write("/joint_states", message, now)
        if scene.time + 1e-9 >= self._next_truth:
            self._next_truth += 1.0 / TRUTH_RATE
            self._write(self._status_topic, String(data=json.dumps({"stamp": now * 1e-9, **scene.task_status()})), now)
            for name, pose in scene.task_poses().items():
                self._write(f"/{name}/pose", self._pose(pose, now), now)

    @staticmethod
    def _pose(pose: Pose, stamp: int) -> PoseStamped:
        message = PoseStamped(pose=pose_to_msg(pose))
        message.header.stamp, message.header.frame_id = _time(stamp), BASE_FRAME
        return message

    def event(self, name: str, **fields) -> None:
        """An event (JSON on ``/kp_demo/events``) at the last written stamp."""
        if self._now is None:
            raise RuntimeError("SceneBag.event: nothing observed yet")
        self._write("/kp_demo/events", String(data=json.dumps({"event": name, "stamp": self._now * 1e-9, **fields})),
                    self._now)

    def wrench(self, force: Sequence[float]) -> None:
        """A hand wrench at the TCP (N, in the base's axes) on ``/sim/hand_wrench`` at the last written stamp."""
        message = WrenchStamped()
        message.header.stamp, message.header.frame_id = _time(self._now), BASE_FRAME
        message.wrench.force.x, message.wrench.force.y, message.wrench.force.z = (float(f) for f in force)
        self._write("/sim/hand_wrench", message, self._now)

    def close(self) -> None:
        self.writer.close()

    def __enter__(self) -> SceneBag:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- teaching -------------------------------------------------------------------------------

def teach_demonstrations(task: str, folder: Path, count: int, seed: int = 0) -> list[Path]:
    """Teach ``count`` demonstrations of ``task`` and write them to ``folder/demo_00N.json``.

    Demonstration k (from 0) is taught from the task's k-th preset with the teaching seed
    ``seed + k``; one the teacher fails (peg not inserted or touching the obstacle, plate left more
    than 3 cm from the centre) raises RuntimeError.
    """
    names = [s.name for s in PEG_DEMO_SCENARIOS] if task == "peg_in_hole" else list(PLATE_SCENARIO_NAMES)
    if not 1 <= count <= len(names):
        raise ValueError(f"{task}: demonstrations: expected 1..{len(names)}, got {count}")
    paths = []
    for k, name in enumerate(names[:count]):
        demonstration, failure = _teach_one(task, name, seed + k)
        if failure:
            raise RuntimeError(f"{task}: the scripted teacher failed in {name}: {failure}")
        document = demonstration.to_document()
        Demonstration.from_document(document, name)  # valid, or stop here
        paths.append(atomic_write_json(folder / f"demo_{k + 1:03d}.json", document))
    return paths


def _teach_and_learn(task: str, out: Path, demos: int, seed: int, learn_from: Callable[[Path], KPModel],
                     started: float) -> tuple[KPModel, Path]:
    """Teach ``demos`` demonstrations of ``task`` into ``out/demos/<task>/``, learn from those files with
    ``learn_from`` and write ``out/model_<task>.json``; the model and its path."""
    folder = out / "demos" / task
    teach_demonstrations(task, folder, demos, seed)
    model = learn_from(folder)
    model_path = model.save(out / f"model_{task}.json")
    _log(f"{task}: taught {demos} -> {folder}, learned {model_path.name} ({time.monotonic() - started:.0f} s)")
    return model, model_path


def _teach_one(task: str, name: str, seed: int) -> tuple[Demonstration, str]:
    """One demonstration, and why it failed ('' if it did not)."""
    if task == "peg_in_hole":
        demonstration, status = teach_peg(name, seed)
        bad = not status.inserted or status.obstacle_contacts or status.arm_obstacle_contacts
        return demonstration, f"{status.to_dict()}" if bad else ""
    demonstration, distance = teach_plate(name, seed)
    return demonstration, f"plate left {1e3 * distance:.0f} mm from the centre" if distance > 0.03 else ""


# -- peg-in-hole ----------------------------------------------------------------------------

@dataclass
class PegDemoResult:
    """The peg-in-hole part as written to summary.json (lengths in m, wall times in s).

    ``inserted`` counts the trials inserted to full depth, ``obstacle_contacts`` the steps in
    which the peg touched the obstacle over all trials, ``max_insertion_error_m`` the largest
    distance of a trial's final peg tip from the hole's bottom centre; ``per_trial`` has each
    trial's :class:`~sim_bridge.peg_trials.TrialResult` fields with its ``insertion_error_m``
    and ``success``.
    """

    scenario: str
    trials: int
    inserted: int
    obstacle_contacts: int
    max_insertion_error_m: float
    demonstrations: int
    model: str
    mcap: str
    render: str | None
    wall_time_s: float
    per_trial: list[dict] = field(default_factory=list)


def insertion_error(trial: TrialResult) -> float:
    """Distance (m) of the trial's final peg tip from the hole's bottom centre."""
    return float(np.hypot(trial.lateral_error, HOLE_DEPTH - trial.depth))


def run_peg_in_hole(out: Path, demos: int = PEG_DEMOS, trials: int = PEG_TRIALS, seed: int = 0,
                    render: bool = True) -> PegDemoResult:
    """Teach, learn, reproduce ``trials`` shoved trials from unseen starts, record, render (module docstring)."""
    if not 1 <= trials <= len(PEG_TEST_SCENARIOS):
        raise ValueError(f"peg_in_hole: trials: expected 1..{len(PEG_TEST_SCENARIOS)}, got {trials}")
    started = time.monotonic()
    model, model_path = _teach_and_learn("peg_in_hole", out, demos, seed, learn_peg_model, started)
    results = []
    with SceneBag(out / "bags" / "peg_in_hole.mcap", "peg_in_hole", model) as bag:
        def trial(k: int, observe_first: Callable[[PandaScene], None] | None) -> TrialResult:
            scenario = PEG_TEST_SCENARIOS[k].name
            shoves = draw_shoves(np.random.default_rng(seed + k), (0.5, model.basis.duration))  # run_trial's own
            watch = _PegWatch(bag, scenario, seed + k, shoves, observe_first)
            result = run_trial(model, scenario, seed + k, shoves, observe=watch)
            bag.event("trial_done", scenario=scenario, inserted=result.inserted, success=result.success,
                      insertion_error_m=insertion_error(result), obstacle_contacts=result.obstacle_contacts)
            return result

        gif = _rendered(render, out / "render" / "peg_in_hole.gif", "peg_in_hole",
                        lambda capture: results.append(trial(0, capture)))
        if not results:  # no render: the first trial without it
            results.append(trial(0, None))
        results += [trial(k, None) for k in range(1, trials)]
    per_trial = [{**asdict(r), "insertion_error_m": insertion_error(r), "success": r.success} for r in results]
    return PegDemoResult("peg_in_hole", len(results), sum(r.inserted for r in results),
                         sum(r.obstacle_contacts for r in results), max(insertion_error(r) for r in results), demos,
                         str(model_path), str(bag.path), gif, time.monotonic() - started, per_trial)


class _PegWatch:
    """The observer of one peg trial: the bag, the shoves as hand wrenches, obstacle contacts as events."""

    def __init__(self, bag: SceneBag, scenario: str, seed: int, shoves: Sequence[Shove],
                 also: Callable[[PandaScene], None] | None):
        self.bag, self.scenario, self.seed, self.shoves, self.also = bag, scenario, seed, shoves, also
        self._started = False
        self._acting: Shove | None = None
        self._contacts, self._next_check = 0, 0.0

    def __call__(self, scene) -> None:
        bag = self.bag
        bag.observe(scene)
        if not self._started:
            self._started = True
            bag.event("trial_started", scenario=self.scenario, seed=self.seed)
        # run_trial applies a shove from the step at whose start it is due: one control period back
        t = scene.time - scene.control_period
        acting = next((s for s in self.shoves if s.start <= t < s.start + s.duration), None)
        if acting is not self._acting:
            self._acting = acting
            bag.wrench(np.zeros(3) if acting is None else acting.force)
            if acting is not None:
                bag.event("shove", **acting.to_dict())
        if scene.time + 1e-9 >= self._next_check:  # the scene counts contact steps: a check at 30 Hz sees each
            self._next_check += 1.0 / TRUTH_RATE
            contacts = scene.peg_status().obstacle_contacts
            if contacts > self._contacts:
                bag.event("obstacle_contact", steps=contacts)
            self._contacts = contacts
        if self.also is not None:
            self.also(scene)


# -- plate pushing --------------------------------------------------------------------------

@dataclass
class PlateDemoResult:
    """The plate-pushing part as written to summary.json (lengths in m, times in s).

    ``recovered`` counts the disturbances recovered from (:attr:`~sim_bridge.plate_trials.Recovery.recovered`),
    ``final_distance_m`` is the plate's distance from the centre when each disturbance's recovery
    window ended; ``per_disturbance`` has each :class:`~sim_bridge.plate_trials.Recovery`'s fields
    with ``recovered``.
    """

    scenario: str
    disturbances: int
    recovered: int
    final_distance_m: list[float]
    demonstrations: int
    model: str
    mcap: str
    render: str | None
    wall_time_s: float
    per_disturbance: list[dict] = field(default_factory=list)


def run_plate_pushing(out: Path, demos: int = PLATE_DEMOS, disturbances: int = PLATE_DISTURBANCES, seed: int = 0,
                      render: bool = True) -> PlateDemoResult:
    """Teach, learn, run one disturbed session in repeat mode, record, render (module docstring)."""
    if disturbances < 1:
        raise ValueError(f"plate_pushing: disturbances: expected at least 1, got {disturbances}")
    started = time.monotonic()
    model, model_path = _teach_and_learn("plate_pushing", out, demos, seed, learn_plate_model, started)
    recoveries: list[Recovery] = []
    with SceneBag(out / "bags" / "plate_pushing.mcap", "plate_pushing", model) as bag:
        def session(capture: Callable[[PandaScene], None] | None) -> None:
            recoveries.extend(run_session(model, seed, disturbances, observe=_PlateWatch(bag, capture)))

        gif = _rendered(render, out / "render" / "plate_pushing.gif", "plate_pushing", session, fps=5.0)
        if not recoveries:
            session(None)
        for k, r in enumerate(recoveries):
            bag.event("disturbance", index=k + 1, recovered=r.recovered, **asdict(r))
    return PlateDemoResult("plate_pushing", len(recoveries), sum(r.recovered for r in recoveries),
                           [r.final_distance for r in recoveries], demos, str(model_path), str(bag.path), gif,
                           time.monotonic() - started, [{**asdict(r), "recovered": r.recovered} for r in recoveries])


class _PlateWatch:
    """The observer of the plate session: the bag, and each drag's start and end as events."""

    def __init__(self, bag: SceneBag, also: Callable[[PandaScene], None] | None):
        self.bag, self.also = bag, also
        self._dragged = False

    def __call__(self, scene) -> None:
        self.bag.observe(scene)
        dragged = bool(scene.task_status()["dragged"])
        if dragged != self._dragged:
            self._dragged = dragged
            self.bag.event("drag_started" if dragged else "drag_ended", plate=scene.plate_position().tolist())
        if self.also is not None:
            self.also(scene)


# -- both -----------------------------------------------------------------------------------

def _rendered(render: bool, path: Path, view: str, run: Callable[[Callable[[PandaScene], None]], object],
              fps: float = 10.0) -> str | None:
    """``run(capture)`` rendered to ``path`` (its path), or None (``run`` not called) without rendering."""
    if not render:
        return None
    from sim_bridge.render import render_as_it_runs, rendering_available
    available, why = rendering_available()
    if not available:
        _log(f"no render: {why}")
        return None
    return str(render_as_it_runs(run, path, fps=fps, camera=view))


def run_tasks(out: Path, tasks: Sequence[str] = TASKS, seed: int = 0, render: bool = True,
              peg_trials: int = PEG_TRIALS, plate_disturbances: int = PLATE_DISTURBANCES) -> list[dict]:
    """Run ``tasks`` (module docstring) into ``out`` (its folders created); their summary entries."""
    unknown = [t for t in tasks if t not in TASKS]
    if unknown:
        raise ValueError(f"tasks: unknown {unknown}; expected some of {', '.join(TASKS)}")
    for folder in ("demos", "bags", "render"):
        (out / folder).mkdir(parents=True, exist_ok=True)
    entries = []
    if "peg_in_hole" in tasks:
        peg = run_peg_in_hole(out, trials=peg_trials, seed=seed, render=render)
        _log(f"peg_in_hole: {peg.inserted} of {peg.trials} inserted, {peg.obstacle_contacts} obstacle contacts, "
             f"max insertion error {1e3 * peg.max_insertion_error_m:.1f} mm ({peg.wall_time_s:.0f} s)")
        entries.append(asdict(peg))
    if "plate_pushing" in tasks:
        plate = run_plate_pushing(out, disturbances=plate_disturbances, seed=seed, render=render)
        _log(f"plate_pushing: {plate.recovered} of {plate.disturbances} disturbances recovered, final distances "
             f"{', '.join(f'{1e3 * d:.0f}' for d in plate.final_distance_m)} mm ({plate.wall_time_s:.0f} s)")
        entries.append(asdict(plate))
    return entries


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m sim_bridge.task_demo", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("out/demo"))
    parser.add_argument("--task", nargs="+", choices=TASKS, default=list(TASKS))
    parser.add_argument("--seed", type=int, default=0, help="teaching and trial seed")
    parser.add_argument("--peg-trials", type=int, default=PEG_TRIALS)
    parser.add_argument("--plate-disturbances", type=int, default=PLATE_DISTURBANCES)
    parser.add_argument("--json", type=Path, help="write the summary entries here")
    parser.add_argument("--no-render", action="store_true")
    args = parser.parse_args(argv)
    from kp_promp.runtime import single_threaded_blas
    _blas = single_threaded_blas()  # noqa: F841
    try:
        entries = run_tasks(args.out, args.task, args.seed, not args.no_render, args.peg_trials,
                            args.plate_disturbances)
    except (RuntimeError, ValueError, TimeoutError) as error:
        print(f"task_demo failed: {error}", file=sys.stderr)
        return 1
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(entries, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
