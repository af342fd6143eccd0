"""The in-process parts of ``make demo`` (sim_bridge/task_demo.py): peg-in-hole and plate pushing, small.

Each task is taught (2 demonstrations, teaching seed 1, so that the files differ from the bundled
ones, which were taught with seed 0), learned from the written files and reproduced once (one shoved
peg trial; a plate session of one drag) in the real MuJoCo scene, without render. The summary entries
are checked against the trial results the bags carry, the models against learning the files again, and
the bags with the mcap library's own decoder and the checks of make demo's drill bags.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_integration import check_logged_at_sim_stamps
from test_visualization import check_description, check_scene, check_tf, decode_bag

from kp_promp.demonstration import load_demonstrations
from kp_promp.model import KPModel
from kp_promp.ros.demo import main as demo_main
from kp_promp.ros.demo import run_demo
from sim_bridge.peg_in_hole import HOLE_DEPTH
from sim_bridge.peg_trials import learn_peg_model
from sim_bridge.plate_pushing import CONTEXT_NAMES
from sim_bridge.plate_trials import learn_plate_model
from sim_bridge.render import render_as_it_runs
from sim_bridge.task_demo import run_peg_in_hole, run_plate_pushing, teach_demonstrations

SEED = 1


@pytest.fixture(scope="module")
def peg(tmp_path_factory):
    out = tmp_path_factory.mktemp("peg")
    result = run_peg_in_hole(out, demos=2, trials=1, seed=SEED, render=False)
    return out, result, decode_bag(result.mcap)


@pytest.fixture(scope="module")
def plate(tmp_path_factory):
    out = tmp_path_factory.mktemp("plate")
    result = run_plate_pushing(out, demos=3, disturbances=1, seed=SEED, render=False)  # one per component
    return out, result, decode_bag(result.mcap)


def _events(messages) -> list[dict]:
    return [json.loads(m.data) for _, m in messages["/kp_demo/events"]]


@pytest.mark.timeout(300)
def test_peg_demonstrations_are_taught_into_files_and_the_model_is_learned_from_them(peg):
    out, result, _ = peg
    files = sorted((out / "demos" / "peg_in_hole").glob("*.json"))
    assert [f.name for f in files] == ["demo_001.json", "demo_002.json"] and result.demonstrations == 2
    for demonstration in load_demonstrations(files):
        assert len(demonstration.key_poses) == 5 and not demonstration.frames and demonstration.context.size == 0
    model = KPModel.load(result.model)
    assert model.to_document() == learn_peg_model(out / "demos" / "peg_in_hole").to_document()
    assert model.to_document() != learn_peg_model().to_document()  # not the bundled demonstrations'


@pytest.mark.timeout(300)
def test_peg_summary_counts_the_trials_the_bag_records(peg):
    _, result, (messages, _, _) = peg
    assert result.scenario == "peg_in_hole" and result.trials == len(result.per_trial) == 1
    (trial,) = result.per_trial
    assert result.inserted == int(trial["inserted"]) and result.obstacle_contacts == trial["obstacle_contacts"]
    assert result.max_insertion_error_m == pytest.approx(np.hypot(trial["lateral_error"], HOLE_DEPTH - trial["depth"]),
                                                         abs=1e-12)
    events = _events(messages)
    (done,) = [e for e in events if e["event"] == "trial_done"]
    assert (done["scenario"], done["inserted"], done["obstacle_contacts"]) == (
        trial["scenario"], trial["inserted"], trial["obstacle_contacts"])
    assert done["insertion_error_m"] == pytest.approx(result.max_insertion_error_m, abs=1e-12)
    # the shoves, as the sim's hand-wrench input: each one's force at its start, zero at its end
    forces = [[w.wrench.force.x, w.wrench.force.y, w.wrench.force.z] for _, w in messages["/sim/hand_wrench"]]
    expected = [f for shove in trial["shoves"] for f in (shove["force"], [0.0, 0.0, 0.0])]
    assert np.allclose(forces, expected, atol=1e-12)
    starts = [e["stamp"] for e in events if e["event"] == "shove"]
    # logged after the step it begins in: at most two control periods after its start
    assert all(0 <= stamp - shove["start"] <= 2e-3 + 1e-9 for stamp, shove in zip(starts, trial["shoves"], strict=True))
    # the last status is the scored end: its depth and lateral error are the trial's
    status = json.loads(messages["/sim/peg_in_hole/status"][-1][1].data)
    assert status["depth"] == pytest.approx(trial["depth"], abs=2e-3)
    assert status["obstacle_contacts"] == trial["obstacle_contacts"]


@pytest.mark.timeout(300)
def test_peg_bag_draws_in_foxglove_on_the_sims_clock(peg):
    _, result, (messages, channels, _) = peg
    check_logged_at_sim_stamps(result.mcap)
    check_tf(messages, frames=())
    check_description(messages, channels)
    check_scene(messages, "peg_in_hole")
    (_, markers), *_ = messages["/kp_viz/model"]
    assert {m.ns for m in markers.markers} >= {"key_positions", "mean_path", "tube_2sigma"}
    assert KPModel.from_json(messages["/kp_learner/model"][0][1].data).to_document() == \
        KPModel.load(result.model).to_document()


@pytest.mark.timeout(300)
def test_plate_demonstrations_carry_the_context_and_the_model_is_learned_from_them(plate):
    out, result, _ = plate
    folder = out / "demos" / "plate_pushing"
    files = sorted(folder.glob("*.json"))
    assert [f.name for f in files] == ["demo_001.json", "demo_002.json", "demo_003.json"]
    demonstrations = load_demonstrations(files)
    assert all(d.context_names == CONTEXT_NAMES and d.context.shape == (2,) for d in demonstrations)
    assert not np.allclose(demonstrations[0].context, demonstrations[1].context, atol=0.01)  # other plate positions
    model = KPModel.load(result.model)
    assert model.context_dim == 2
    assert model.to_document() == learn_plate_model(folder).to_document()


@pytest.mark.timeout(300)
def test_plate_summary_matches_each_disturbance_and_the_bag(plate):
    _, result, (messages, channels, _) = plate
    assert result.scenario == "plate_pushing" and result.disturbances == len(result.per_disturbance) == 1
    assert result.recovered == sum(d["recovered"] for d in result.per_disturbance)
    assert result.final_distance_m == [d["final_distance"] for d in result.per_disturbance]
    events = _events(messages)
    outcomes = [e for e in events if e["event"] == "disturbance"]
    assert [(e["recovered"], e["final_distance"]) for e in outcomes] == [
        (d["recovered"], d["final_distance"]) for d in result.per_disturbance]
    drags = [e for e in events if e["event"] == "drag_started"]
    assert len(drags) == len([e for e in events if e["event"] == "drag_ended"]) == 1
    # the drag moved the plate by what the disturbance reports
    (start,), (end,) = drags, [e for e in events if e["event"] == "drag_ended"]
    assert np.linalg.norm(np.subtract(end["plate"], start["plate"])) == pytest.approx(
        result.per_disturbance[0]["displaced"], abs=0.005)
    # the plate's final distance, from its last pose in the bag
    (_, last), *_ = messages["/plate/pose"][::-1]
    assert np.hypot(last.pose.position.x - 0.55, last.pose.position.y) == pytest.approx(
        result.final_distance_m[-1], abs=0.005)
    check_logged_at_sim_stamps(result.mcap)
    plate_tf = {log: m.transforms[0] for log, m in messages["/tf"] if m.transforms[0].child_frame_id == "plate"}
    assert len(plate_tf) == len(messages["/plate/pose"]) > 10
    check_tf(messages, frames=("plate",))
    check_description(messages, channels)
    check_scene(messages, "plate_pushing")


def test_bad_counts_are_refused_before_anything_runs(tmp_path):
    with pytest.raises(ValueError, match="trials: expected 1..10"):
        run_peg_in_hole(tmp_path, trials=0)
    with pytest.raises(ValueError, match="disturbances: expected at least 1"):
        run_plate_pushing(tmp_path, disturbances=0)
    with pytest.raises(ValueError, match="demonstrations: expected 1..8"):
        teach_demonstrations("peg_in_hole", tmp_path, 9)
    with pytest.raises(ValueError, match="tasks: expected some of drill, peg_in_hole, plate_pushing"):
        run_demo(tmp_path / "demo", tasks=("drill", "peg"))
    with pytest.raises(SystemExit):
        demo_main(["--task", "peg"])
    with pytest.raises(ValueError, match="observed no step"):
        render_as_it_runs(lambda observe: None, tmp_path / "none.gif")
    assert not list(tmp_path.iterdir())
