"""The paper's user study (section V), with simulated participants: ``kp-promp study``.

Protocol, as in the paper
-------------------------
* 8 participants per method (between subjects): method KP (key positions, learned by
  :func:`kp_promp.model.learn`) and method FT (full trajectories, a ProMP learned by
  :func:`kp_promp.promp_baseline.learn_ft`).
* Each participant gives one demonstration at each of the 8 demonstration drill poses
  (``demo1..demo8``, which alternate the target box T1/T2 and 4 start configurations), in
  an order drawn for the participant, by kinesthetic teaching through the physics
  (:func:`sim_bridge.teacher.teach_in_scene`). A demonstration fails, and is excluded,
  when its own pick (the drill stays between the fingers during the transport) or place
  (it ends in a box) failed.
* Per participant three models, from the first 4, the first 6 and all successful
  demonstrations; each runs, with the same :class:`~kp_promp.skill.SkillController` and the
  same :data:`GAINS` for both methods, on the 5 novel static drill poses (``test1..test5``,
  the true pose given at the start, as the paper's prerecorded poses) and the handover
  (the drill is pushed towards the arm; only the wrist camera's estimates update it, with
  noise, latency, drop-outs and the field-of-view check on).
* Score: 1 for a pick and 1 for a place per run (:func:`kp_promp.evaluation.score_pick_and_place`),
  so sigma in 0..12 per participant and model; the acceleration effort e (eq. 11) of the
  TCP path of every static run, and of every successful demonstration's active part.

Simulated participants (:func:`draw_participant`)
-------------------------------------------------
Everyone is drawn from one population of novices, the same for both methods; only the
interface differs. Each person trait of :class:`~sim_bridge.teacher.TeachingStyle` (hand
speed and its variability, turning speed, hesitation probability and length, correction
probability and overshoot, placement and orientation noise, the wait before acting,
tremor and drift) is the teacher's default times a factor drawn log-uniformly in
[1/1.5, 1.5], independently per trait and person. The defaults were written for the
teacher (issue 5) before this study existed; the spread is one round number for every
trait; the model was fixed before the first study run and never changed after looking at
results. The interface: a KP participant stops at each of the 5 key positions (the start,
pre-grasp and grasp for the pick, above the box and release for the place) to say
"insert here"; an FT participant only says start and finish, so stops only where the
gripper acts (grasp, release) and passes the pre-grasp and the pose above the box as via
points. Both are subject to the per-stroke speed changes, hesitations and corrections.

Runs happen in-process on :class:`~sim_bridge.sim.PandaScene`, lockstep at 1 kHz: the same
physics and camera model as the ``sim_bridge`` node, without DDS in between. Everything is
seeded from one study seed; work is spread over worker processes whose scheduling does not
change any result.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import multiprocessing
import platform
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from kp_promp.demonstration import Demonstration
from kp_promp.documents import read_json
from kp_promp.evaluation import acceleration_effort, score_pick_and_place
from kp_promp.model import Regularization, learn
from kp_promp.promp_baseline import TrajectoryDemonstration, learn_ft, segment
from kp_promp.robot import PandaModel
from kp_promp.runtime import single_threaded_blas
from kp_promp.skill import ControllerGains, SkillController
from sim_bridge.camera import CameraConfig
from sim_bridge.scenarios import DEMO_SCENARIOS, DRILL_MASS, TEST_SCENARIOS
from sim_bridge.sim import PandaScene
from sim_bridge.teacher import HandTeacher, TeachingResult, TeachingStyle, teach_in_scene, teaching_plan

__all__ = ["GAINS", "HANDOVER_CAMERA", "METHODS", "Participant", "StudyConfig", "WatchedScene", "draw_participant",
           "main", "reproduce", "run_study", "teach_demonstration"]

METHODS = ("KP", "FT")
#: Person traits of TeachingStyle that differ between participants.
VARIED_TRAITS = ("speed", "speed_variability", "angular_speed", "hesitation_probability", "hesitation_duration",
                 "correction_probability", "overshoot", "placement_noise", "orientation_noise", "dwell",
                 "tremor_force", "drift")
#: Each trait is the default times a factor log-uniform in [1 / TRAIT_SPREAD, TRAIT_SPREAD].
TRAIT_SPREAD = 1.5
#: Numbers of demonstrations the models are learned from (None: all successful ones).
DEMO_COUNTS = (4, 6, None)
HANDOVER = "handover"
#: Control design of both methods: the package's defaults, carrying the 1 kg drill after a grasp.
GAINS = ControllerGains(payload_mass=DRILL_MASS)
#: Limits of KP's timing (the paper's, section V-A).
V_MAX, A_MAX = 0.15, 2.0
#: Wrist camera in the handover: the sim node's defaults with the field-of-view check on.
HANDOVER_CAMERA = CameraConfig(dropout=0.05, fov_check=True)
#: Sampling of the TCP path (s) for e, the same for demonstrations and reproductions.
PATH_PERIOD = 0.01
#: Drill status sampling for the scores (control periods).
STATUS_EVERY = 20
#: After a run (the skill done, the teacher finished) the scene goes on this long (s) so the drill can land.
LANDING_TIME = 1.0
#: Time (s) allowed after the grasp and after the release before the drill's state counts: the sim's
#: fingers take about half a second to let go of the squeezed drill, which then falls a few centimetres.
SCORE_SETTLE = 1.0
#: Sim time (s) a run may take beyond the model's duration and two gripper dwells.
RUN_MARGIN = 15.0

_ROBOT: PandaModel | None = None


def _robot() -> PandaModel:
    """The controller's Pinocchio model, one per process."""
    global _ROBOT
    if _ROBOT is None:
        _ROBOT = PandaModel()
    return _ROBOT


@dataclass(frozen=True)
class StudyConfig:
    """What to run: participants per method, test scenarios, seed, worker processes."""

    participants: int = 8
    tests: tuple[str, ...] = tuple(s.name for s in TEST_SCENARIOS) + (HANDOVER,)
    seed: int = 0
    workers: int = 2

    def __post_init__(self) -> None:
        if self.participants < 1 or self.workers < 1:
            raise ValueError("participants and workers must be positive")

    @classmethod
    def quick(cls, seed: int = 0, workers: int = 2) -> StudyConfig:
        """2 participants per method, one static test pose and the handover."""
        return cls(2, (TEST_SCENARIOS[0].name, HANDOVER), seed, workers)


def derive_seed(study_seed: int, *keys: int) -> int:
    """A 32-bit seed for one purpose (``keys``) of a study, independent of the others."""
    return int(np.random.SeedSequence([study_seed, *keys]).generate_state(1)[0])


# ---------------------------------------------------------------------------------- participants
@dataclass(frozen=True)
class Participant:
    """A simulated person: method, index, seed, teaching style and the order of the demo scenarios."""

    method: str
    index: int
    seed: int
    style: TeachingStyle
    order: tuple[str, ...]

    @property
    def name(self) -> str:
        return f"{self.method}{self.index + 1}"


def draw_participant(method: str, index: int, study_seed: int) -> Participant:
    """Participant ``index`` of ``method`` from the population of novices (module docstring)."""
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    seed = derive_seed(study_seed, METHODS.index(method), index)
    rng = np.random.default_rng(seed)
    default = TeachingStyle()
    traits = {}
    for name in VARIED_TRAITS:
        factor = float(np.exp(rng.uniform(-np.log(TRAIT_SPREAD), np.log(TRAIT_SPREAD))))
        value = getattr(default, name)
        traits[name] = tuple(v * factor for v in value) if isinstance(value, tuple) else value * factor
    style = dataclasses.replace(default, insert_keys=method == "KP", **traits)
    order = tuple(DEMO_SCENARIOS[k].name for k in rng.permutation(len(DEMO_SCENARIOS)))
    return Participant(method, index, seed, style, order)


def participant_plan(method: str, scenario) -> list:
    """The teaching plan: KP stops at every key position, FT only where the gripper acts."""
    plan = teaching_plan(scenario)
    if method == "KP":
        return plan
    return [w if w.action else dataclasses.replace(w, key=False) for w in plan]


# ---------------------------------------------------------------------------------- the scene
class WatchedScene(PandaScene):
    """A :class:`PandaScene` that logs the drill's status and the gripper commands, for scoring.

    Every :data:`STATUS_EVERY` steps it samples (time, held, box, drill height); every
    :meth:`gripper` call is logged as (time, grasp).
    """

    def __init__(self, *args, **kwargs):
        self.status: list[tuple[float, bool, str | None, float]] = []
        self.gripper_log: list[tuple[float, bool]] = []
        self._steps = 0
        super().__init__(*args, **kwargs)

    def reset(self, scenario=None, seed=None):
        state = super().reset(scenario, seed)
        self.status.clear()
        self.gripper_log.clear()
        self._steps = 0
        return state

    def gripper(self, grasp: bool) -> None:
        super().gripper(grasp)
        self.gripper_log.append((self.time, bool(grasp)))

    def step(self, torque=None):
        state = super().step(torque)
        self._steps += 1
        if self._steps % STATUS_EVERY == 0:
            status = self.drill_status()
            self.status.append((state.time, status.held, status.box, float(status.pose.position[2])))
        return state

    def score(self):
        """Pick and place of what happened so far (:func:`score_pick_and_place`)."""
        close = next((t for t, grasp in self.gripper_log if grasp), None)
        release = next((t for t, grasp in self.gripper_log if not grasp and close is not None and t > close), None)
        if len(self.status) < 3:
            return score_pick_and_place(np.arange(3.0), [False] * 3, [None] * 3, np.zeros(3), None, None)
        t, held, box, z = zip(*self.status)
        return score_pick_and_place(np.array(t), held, box, np.array(z), close, release, settle=SCORE_SETTLE)


# ---------------------------------------------------------------------------------- teaching
@dataclass
class DemoRecord:
    """One demonstration of one participant (``demo`` is what its method learns from, if it succeeded)."""

    participant: str
    position: int
    scenario: str
    success: bool
    reason: str
    duration: float
    active_duration: float | None
    effort: float | None
    wall_time: float
    demo: Demonstration | TrajectoryDemonstration | None = field(default=None, repr=False)

    def summary(self) -> dict:
        return {k: v for k, v in asdict(self).items() if k != "demo"}


def _trajectory(result: TeachingResult, source: str) -> TrajectoryDemonstration:
    return TrajectoryDemonstration(result.time, result.tcp_positions, result.tcp_orientations, result.gripper_width,
                                   {"drill": result.drill_start}, source)


def teach_demonstration(participant: Participant, position: int) -> DemoRecord:
    """Demonstration ``position`` (0..7) of a participant, scored and, if successful, prepared."""
    started = time.perf_counter()
    name = participant.order[position]
    seed = derive_seed(participant.seed, position)
    scene = WatchedScene(name, seed=seed)
    teacher = HandTeacher(participant_plan(participant.method, scene.scenario), participant.style, seed=seed,
                          model=_robot())
    result = teach_in_scene(scene, teacher)
    for _ in range(int(round(LANDING_TIME / scene.control_period))):  # the person has let go; the drill lands
        scene.step()
    score = scene.score()
    source = f"{participant.name}/{position + 1}-{name}"
    trajectory = _trajectory(result, source)
    active, effort, demo = None, None, None
    success = score.grasp and score.place
    if success:
        events = segment(trajectory)
        cut = slice(events.start, events.end + 1)
        active = float(trajectory.time[cut][-1] - trajectory.time[cut][0])
        effort = acceleration_effort(trajectory.time[cut], trajectory.positions[cut])
        demo = Demonstration.from_document(result.document(), source) if participant.method == "KP" else trajectory
    return DemoRecord(participant.name, position, name, success, score.reason, float(result.time[-1]), active, effort,
                      time.perf_counter() - started, demo)


# ---------------------------------------------------------------------------------- evaluation
def learn_model(method: str, demos: Sequence, seed: int):
    """The method's model; two mixture components (two boxes) when there are two demonstrations or more."""
    components = min(2, len(demos))
    if method == "KP":
        return learn(demos, V_MAX, A_MAX, frames=("drill",), components=components, regularization=Regularization(),
                     seed=seed)
    return learn_ft(demos, frames=("drill",), components=components, regularization=Regularization(), seed=seed)


@dataclass
class RunRecord:
    """One reproduction: scores, effort e (static runs), durations, why it failed."""

    participant: str
    demos: int
    scenario: str
    grasp: bool
    place: bool
    reason: str
    effort: float | None
    duration: float
    wall_time: float
    camera_updates: int = 0

    @property
    def points(self) -> int:
        return int(self.grasp) + int(self.place)


def reproduce(model, scenario: str, seed: int, gains: ControllerGains = GAINS) -> tuple[RunRecord, dict]:
    """Run a model once on ``scenario`` in the sim; returns the record and the TCP path.

    Static scenarios get the true drill pose once at the start; the handover starts from
    the drill's initial pose and then follows the wrist camera's estimates (the newest
    one each cycle), which the controller ignores while it holds the drill.
    """
    started = time.perf_counter()
    handover = scenario == HANDOVER
    scene = WatchedScene(scenario, seed=seed, camera=HANDOVER_CAMERA if handover else None)
    controller = SkillController(model, gains, robot=_robot(), dt=scene.control_period)
    state = scene.state()
    for event in controller.start(state.position[:7], state.velocity[:7], {"drill": scene.scenario.drill}):
        scene.gripper(event.action == "close")
    every = int(round(PATH_PERIOD / scene.control_period))
    limit = model.basis.duration + 2 * gains.gripper_dwell + RUN_MARGIN
    times, path, reason, done_at, updates, step = [], [], "", None, 0, 0
    while scene.time < limit and (done_at is None or scene.time < done_at + LANDING_TIME):
        if handover:
            measurements = scene.camera_measurements()
            if measurements and controller.set_frames({"drill": measurements[-1].pose}):
                updates += 1
        result = controller.step(state.position[:7], state.velocity[:7], scene.control_period, scene.gripper_width)
        if result.torque is None:
            reason = f"controller refused: {result.reason}"
            break
        for event in result.events:
            scene.gripper(event.action == "close")
        if step % every == 0 and done_at is None:
            times.append(scene.time)
            path.append(scene.tcp_pose().position)
        state = scene.step(result.torque)
        step += 1
        if result.done and done_at is None:
            done_at = scene.time
    if done_at is None and not reason:
        reason = f"not done after {limit:.0f} s"
    score = scene.score()
    effort = acceleration_effort(np.array(times), np.array(path)) if not handover and len(times) > 3 else None
    record = RunRecord("", 0, scenario, score.grasp, score.place, reason or score.reason, effort,
                       float(scene.time), time.perf_counter() - started, updates)
    return record, {"t": np.array(times), "tcp": np.array(path)}


def evaluate(participant: Participant, count: int | None, demos: Sequence, tests: Sequence[str],
             study_seed: int) -> dict:
    """Learn from the first ``count`` (None: all) successful demonstrations and run every test."""
    used = list(demos if count is None else demos[:count])
    label = "all" if count is None else str(count)
    entry = {"participant": participant.name, "method": participant.method, "model": label, "demos_used": len(used),
             "runs": []}
    if not used:
        entry["learning_error"] = "no successful demonstration"
        return entry
    started = time.perf_counter()
    model_seed = derive_seed(study_seed, 100 + METHODS.index(participant.method), participant.index, len(used))
    try:
        model = learn_model(participant.method, used, model_seed)
    except ValueError as error:
        entry["learning_error"] = str(error)
        return entry
    entry["learning_time"] = time.perf_counter() - started
    entry["model_duration"] = model.basis.duration
    for k, scenario in enumerate(tests):
        record, _ = reproduce(model, scenario, derive_seed(model_seed, k))
        record.participant, record.demos = participant.name, len(used)
        entry["runs"].append({**asdict(record), "points": record.points, "static": scenario != HANDOVER})
    return entry


# ---------------------------------------------------------------------------------- orchestration
_BLAS = None


def _init_worker() -> None:
    global _BLAS
    _BLAS = single_threaded_blas()  # kept for the life of the worker


def _teach_task(task: tuple[Participant, int]) -> DemoRecord:
    return teach_demonstration(*task)


def _evaluate_task(task: tuple) -> dict:
    return evaluate(*task)


def _map(pool, function, tasks: list, progress: str) -> list:
    """``function`` over ``tasks`` in the pool, results in the order of the tasks."""
    results, started = [], time.perf_counter()
    for k, result in enumerate(pool.imap(function, tasks), 1):
        results.append(result)
        print(f"[study] {progress} {k}/{len(tasks)} ({time.perf_counter() - started:.0f} s)", file=sys.stderr,
              flush=True)
    return results


def run_study(config: StudyConfig) -> dict:
    """Teach, learn and evaluate every participant; returns all raw results (JSON-ready)."""
    started, code = time.perf_counter(), _code_version()  # the code the workers load now, not at the end
    participants = [draw_participant(m, i, config.seed) for m in METHODS for i in range(config.participants)]
    context = multiprocessing.get_context("spawn")
    with context.Pool(config.workers, initializer=_init_worker) as pool:
        teaching = _map(pool, _teach_task, [(p, k) for p in participants for k in range(len(p.order))], "teaching")
        taught = time.perf_counter() - started
        demos = {p.name: [r.demo for r in teaching if r.participant == p.name and r.success] for p in participants}
        tasks = [(p, count, demos[p.name], config.tests, config.seed) for p in participants for count in DEMO_COUNTS]
        models = _map(pool, _evaluate_task, tasks, "models")
    results = {
        "config": {**asdict(config), "tests": list(config.tests)},
        "settings": _settings(),
        "code": code,
        "participants": [{"name": p.name, "method": p.method, "seed": p.seed, "order": list(p.order),
                          "style": asdict(p.style)} for p in participants],
        "demonstrations": [r.summary() for r in teaching],
        "models": models,
        "timing": {"teaching_s": taught, "total_s": time.perf_counter() - started, "workers": config.workers,
                   "machine": f"{platform.machine()}, {multiprocessing.cpu_count()} CPUs, Python "
                              f"{platform.python_version()}"},
    }
    return json.loads(json.dumps(results))  # plain JSON types: the same data as the saved results.json


def _code_version() -> dict:
    """The git commit the study ran from and the Python files that differ from it (None outside a checkout)."""
    root = Path(__file__).resolve().parents[1]
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=root, timeout=10)
        status = subprocess.run(["git", "status", "--porcelain"], capture_output=True, text=True, cwd=root,
                                timeout=10)
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "changed": None}
    if commit.returncode != 0:
        return {"commit": None, "changed": None}
    changed = sorted(line[3:] for line in status.stdout.splitlines() if line.endswith(".py"))
    return {"commit": commit.stdout.strip(), "changed": changed}


def _settings() -> dict:
    return {"gains": asdict(GAINS), "handover_camera": asdict(HANDOVER_CAMERA), "v_max": V_MAX, "a_max": A_MAX,
            "regularization": asdict(Regularization()), "trait_spread": TRAIT_SPREAD,
            "varied_traits": list(VARIED_TRAITS), "path_period": PATH_PERIOD, "landing_time": LANDING_TIME}


def main(argv: Sequence[str] | None = None) -> int:
    """``kp-promp study [--quick] -o DIR``: run the simulated study and write its report."""
    parser = argparse.ArgumentParser(prog="kp-promp study", description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", type=Path, required=True, help="folder for report.md, PNGs, results.json")
    parser.add_argument("--quick", action="store_true",
                        help="2 participants per method, tests test1 and handover (minutes instead of half an hour)")
    parser.add_argument("--seed", type=int, default=0, help="study seed (participants, teaching, camera)")
    parser.add_argument("--workers", type=int, default=2, help="worker processes")
    parser.add_argument("--from-results", type=Path, metavar="JSON",
                        help="do not run anything: write the report again from a results.json of an earlier run")
    args = parser.parse_args(argv)
    from sim_bridge.study_report import write_report
    if args.from_results is not None:
        try:
            results = read_json(args.from_results)
        except ValueError as error:  # names the file
            print(f"kp-promp study: error: {error}", file=sys.stderr)
            return 2
    else:
        config = StudyConfig.quick(args.seed, args.workers) if args.quick else StudyConfig(seed=args.seed,
                                                                                           workers=args.workers)
        results = run_study(config)
        results["config"]["quick"] = args.quick
    written = write_report(results, args.output)
    print(json.dumps({"written": [str(p) for p in written], "total_s": round(results["timing"]["total_s"], 1)},
                     indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
