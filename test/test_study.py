"""The simulated user study: participants, scoring of real sim runs, effort, statistics, ``kp-promp study``."""

import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from kp_promp.evaluation import acceleration_effort
from kp_promp.robot import READY_CONFIGURATION, PandaModel
from sim_bridge.control import JointImpedanceIK, LinearMotion, solve_ik
from sim_bridge.scenarios import ABOVE_BOX_POSES, GRASP_IN_DRILL, PREGRASP_IN_DRILL, RELEASE_POSES, make_scenario
from sim_bridge.study.participants import TRAIT_SPREAD, VARIED_TRAITS, draw_participant, participant_plan
from sim_bridge.study.protocol import LANDING_TIME, METHODS, PATH_PERIOD, StudyConfig
from sim_bridge.study.scene import WatchedScene
from sim_bridge.study.statistics import bootstrap_median_difference, mann_whitney, shapiro, summarize
from sim_bridge.study.teaching import teach_demonstration
from sim_bridge.teacher import TeachingStyle

ROOT = Path(__file__).resolve().parents[1]


def test_participants_are_seeded_and_come_from_one_population():
    first, again = draw_participant("KP", 0, 0), draw_participant("KP", 0, 0)
    assert first == again
    assert draw_participant("KP", 1, 0).style != first.style and draw_participant("KP", 0, 1).style != first.style
    default = TeachingStyle()
    people = [draw_participant(m, i, 0) for m in METHODS for i in range(8)]
    for person in people:
        assert person.style.insert_keys == (person.method == "KP")
        assert sorted(person.order) == [f"demo{k}" for k in range(1, 9)]
        for name in VARIED_TRAITS:
            ratio = np.asarray(getattr(person.style, name)) / np.asarray(getattr(default, name))
            assert np.all(ratio >= 1 / TRAIT_SPREAD - 1e-12) and np.all(ratio <= TRAIT_SPREAD + 1e-12), name
    speeds = [p.style.speed / default.speed for p in people]
    assert max(speeds) > 1.2 and min(speeds) < 1 / 1.2, "the spread is used"
    with pytest.raises(ValueError, match="method"):
        draw_participant("XY", 0, 0)


def test_ft_participants_stop_only_where_the_gripper_acts():
    scenario = make_scenario("demo3")
    assert [w.key for w in participant_plan("KP", scenario)] == [True, True, False, True, True]
    assert [w.key for w in participant_plan("FT", scenario)] == [False, True, False, False, True]


def scripted_run(destination: str, grasp_force: float = 30.0):
    """Grasp the drill of demo1 with a joint impedance, lift it, carry it to ``destination`` ("box": into T1,
    "table": beside it, "lift": nowhere, where it was lifted) and open the hand."""
    scenario = make_scenario("demo1")
    robot = PandaModel()
    q = solve_ik(robot, scenario.drill * PREGRASP_IN_DRILL, READY_CONFIGURATION)
    scene = WatchedScene(dataclasses.replace(scenario, start_configuration=q), grasp_force=grasp_force)
    controller = JointImpedanceIK(q, scene.control_period, model=robot)
    grasp = scenario.drill * GRASP_IN_DRILL
    lifted = grasp.translated([0.0, 0.0, 0.10])
    path = {"box": [ABOVE_BOX_POSES["T1"], RELEASE_POSES["T1"]], "table": [lifted.translated([0.0, 0.25, 0.0])],
            "lift": [lifted]}
    legs = [(scene.tcp_pose(), grasp, None), (grasp, grasp, True), (grasp, lifted, None)]
    for start, end in zip([lifted] + path[destination][:-1], path[destination]):
        legs.append((start, end, None))
    legs.append((path[destination][-1], path[destination][-1], False))
    for start, end, grasping in legs:
        if grasping is not None:
            scene.gripper(grasping)
        motion = LinearMotion(start, end, speed=0.15, min_duration=0.8)
        for k in range(int(round(motion.duration / scene.control_period))):
            state = scene.state()
            scene.step(controller.torque(state.position[:7], state.velocity[:7], motion.pose(k * scene.control_period)))
    for _ in range(int(round(LANDING_TIME / scene.control_period))):
        scene.step(controller.torque(scene.state().position[:7], scene.state().velocity[:7], path[destination][-1]))
    return scene.score()


def test_scoring_a_good_pick_and_place_in_the_sim():
    score = scripted_run("box")
    assert (score.grasp, score.place) == (True, True)


def test_scoring_detects_a_missed_box_in_the_sim():
    score = scripted_run("table")
    assert score.grasp and not score.place and score.reason == "not in a box"


def test_scoring_detects_a_dropped_drill_in_the_sim():
    score = scripted_run("lift", grasp_force=2.0)  # too weak to carry the 1 kg drill: it slips out
    assert not score.grasp and score.reason == "dropped or not lifted"


def test_effort_at_the_study_sampling_matches_the_hand_computation():
    """A minimum-jerk stroke of d in T: int yddot^2 dt = (d^2 / T^3) int_0^1 (60 s (1 - s)(1 - 2 s))^2 ds
    = (d^2 / T^3) 3600 / 210."""
    d, duration = 0.3, 2.0
    t = np.arange(0.0, duration + 1e-9, PATH_PERIOD)
    s = t / duration
    y = np.outer(d * (10 * s**3 - 15 * s**4 + 6 * s**5), [0.6, 0.8, 0.0])
    assert acceleration_effort(t, y) == pytest.approx(d**2 / duration**3 * 3600 / 210, rel=5e-3)


def test_a_demonstration_is_scored_and_reproducible_for_its_seed():
    person = draw_participant("FT", 0, 0)
    first, again = teach_demonstration(person, 3), teach_demonstration(person, 3)
    assert first.success and first.reason == ""
    assert first.effort == again.effort and first.duration == again.duration
    assert 0 < first.active_duration < first.duration
    np.testing.assert_array_equal(first.demo.positions, again.demo.positions)


def fake_results(kp_points, ft_points, kp_effort, ft_effort):
    """Results with one static run and one handover per participant and model, for the statistics."""
    participants = [{"name": f"{m}{i + 1}", "method": m} for m, points in (("KP", kp_points), ("FT", ft_points))
                    for i in range(len(points))]
    models = []
    for m, points, effort in (("KP", kp_points, kp_effort), ("FT", ft_points, ft_effort)):
        for i, (p, e) in enumerate(zip(points, effort)):
            for model in ("4", "6", "all"):
                runs = [{"scenario": "test1", "points": p[0], "static": True, "effort": e},
                        {"scenario": "handover", "points": p[1], "static": False, "effort": None}]
                models.append({"participant": f"{m}{i + 1}", "method": m, "model": model, "runs": runs})
    demos = [{"participant": p["name"], "success": True, "effort": 2.0, "duration": 30.0, "active_duration": 25.0,
              "reason": ""} for p in participants]
    return {"config": {"seed": 0, "participants": len(kp_points), "tests": ["test1", "handover"]},
            "participants": participants, "models": models, "demonstrations": demos}


def test_statistics_of_the_report():
    kp, ft = [(2, 2), (2, 2), (2, 1), (2, 2)], [(1, 0), (0, 0), (2, 0), (1, 2)]
    results = fake_results(kp, ft, [0.1, 0.2, 0.15, 0.12], [0.5, 0.9, 0.4, 1.5])
    summary = summarize(results)
    assert summary["sigma"]["4"]["KP"]["values"] == [4, 4, 3, 4] and summary["sigma"]["4"]["FT"]["median"] == 1.5
    assert summary["handover"]["all"] == {"KP": 3, "FT": 1}
    expected = stats.mannwhitneyu([0.1, 0.2, 0.15, 0.12], [0.5, 0.9, 0.4, 1.5], alternative="two-sided").pvalue
    assert summary["tests"]["6"]["effort_mwu"]["p"] == pytest.approx(expected)
    assert summary["tests"]["4"]["sigma_median_difference_ci"] == summarize(results)["tests"]["4"][
        "sigma_median_difference_ci"], "seeded bootstrap"
    assert mann_whitney([3, 3], [3, 3])["p"] is None and shapiro([1.0, 1.0, 1.0])["p"] is None
    assert shapiro([1.0, 2.0])["p"] is None and shapiro([1.0, 2.0, 4.0, 8.0])["p"] is not None
    assert bootstrap_median_difference([], [1.0, 2.0], np.random.default_rng(0)) is None
    low, high = bootstrap_median_difference([4, 4, 3, 4], [1, 0, 2, 3], np.random.default_rng(0))
    assert 0.0 < low <= 2.5 <= high <= 4.0, "the interval holds the difference of the medians"
    reference = stats.bootstrap(([4.0, 4, 3, 4], [1.0, 0, 2, 3]), lambda a, b, axis: np.median(a, axis=axis)
                                - np.median(b, axis=axis), n_resamples=10000, method="percentile",
                                rng=np.random.default_rng(0)).confidence_interval
    assert [low, high] == pytest.approx([reference.low, reference.high], rel=1e-12), "scipy's resamples"


#: s: a guard against a hung study, not a budget. The quick study needs about 3.5 CPU-minutes (some 2 minutes
#: alone on 2 cores), and took over 450 s while other processes kept both cores busy.
STUDY_HANG = 1800


@pytest.fixture(scope="module")
def quick_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    result = subprocess.run([sys.executable, "-m", "kp_promp.cli", "study", "--quick", "-o", str(out)],
                            capture_output=True, text=True, cwd=ROOT, timeout=STUDY_HANG)
    assert result.returncode == 0, result.stderr[-3000:]
    return out, result


@pytest.mark.timeout(STUDY_HANG + 60)  # the module fixture's run counts towards the first test using it
def test_kp_promp_study_quick_writes_the_report(quick_study):
    out, result = quick_study
    assert json.loads(result.stdout)["written"] == [str(out / name) for name in
                                                    ("report.md", "success_score.png", "effort.png", "results.json")]
    for figure in ("success_score.png", "effort.png"):
        assert (out / figure).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    results = json.loads((out / "results.json").read_text())
    assert [p["name"] for p in results["participants"]] == ["KP1", "FT1"]
    assert len(results["demonstrations"]) == 16 and len(results["models"]) == 4  # 2 participants x "4", "all"
    assert [m["model"] for m in results["models"][:2]] == ["4", "all"] and results["config"]["models"] == ["4", "all"]
    assert all(len(m["runs"]) == 2 for m in results["models"] if "learning_error" not in m)
    summary = results["summary"]  # the statistics ran on these runs: sigma is the sum of each model's points
    for model in ("4", "all"):
        for method in ("KP", "FT"):
            points = [sum(r["points"] for r in m["runs"]) for m in results["models"]
                      if m["model"] == model and m["method"] == method]
            assert summary["sigma"][model][method]["values"] == points
        assert summary["tests"][model]["sigma_mwu"]["n"] == [1, 1]
    report = (out / "report.md").read_text()
    for heading in ("## Results next to the paper", "## Does it agree with the paper?", "## Statistics",
                    "## Participants", "## Limitations and deviations from the paper"):
        assert heading in report
    assert "| 4 | " in report and "| all | " in report and "| 6 | " not in report and "9.5 vs 4.5" in report


@pytest.mark.timeout(STUDY_HANG + 60)
def test_the_report_is_rendered_again_from_its_results(quick_study, tmp_path):
    out, _ = quick_study
    result = subprocess.run([sys.executable, "-m", "kp_promp.cli", "study", "--from-results",
                             str(out / "results.json"), "-o", str(tmp_path)], capture_output=True, text=True,
                            cwd=ROOT, timeout=120)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "report.md").read_text() == (out / "report.md").read_text()
    bad = subprocess.run([sys.executable, "-m", "kp_promp.cli", "study", "--from-results", str(tmp_path / "none"),
                          "-o", str(tmp_path)], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert bad.returncode == 2 and "kp-promp study: error" in bad.stderr


_ORPHAN_PROBE = """
import multiprocessing, os, sys, time
from concurrent.futures import ProcessPoolExecutor
from sim_bridge.study.runner import _init_worker

def busy(path):
    with open(path, "a") as f:
        f.write(f"{os.getpid()}\\n")
    while True:
        pass

if __name__ == "__main__":
    pool = ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("spawn"), initializer=_init_worker)
    list(pool.map(busy, [sys.argv[1]] * 2))
"""


def test_study_workers_end_when_the_study_process_is_killed(tmp_path):
    """A study killed by a timeout leaves no worker running on as an orphan."""
    script, pids = tmp_path / "probe.py", tmp_path / "pids"
    script.write_text(_ORPHAN_PROBE)
    study = subprocess.Popen([sys.executable, str(script), str(pids)], cwd=ROOT)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and (not pids.exists() or len(pids.read_text().split()) < 2):
        assert study.poll() is None, "the probe ended early"
        time.sleep(0.05)
    workers = [int(p) for p in pids.read_text().split()]
    assert len(workers) == 2
    study.kill()
    study.wait()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(Path(f"/proc/{pid}").exists() for pid in workers):
        time.sleep(0.05)
    alive = [pid for pid in workers if Path(f"/proc/{pid}").exists()]
    for pid in alive:
        os.kill(pid, 9)
    assert not alive, f"workers {alive} outlived the study process"


@pytest.mark.parametrize("models", [("all", "4"), ("4",), ("6", "all"), ("4", "4", "all"), ("4", "8", "all")])
def test_a_study_of_models_out_of_order_or_without_4_and_all_is_refused(models):
    with pytest.raises(ValueError, match="models must be"):
        StudyConfig(models=models)
