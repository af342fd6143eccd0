"""End to end over real DDS, every part a separate process: teach, learn, control in the sim.

The scripted teacher guides the simulated arm by the hand and calls the recorder's
services; the learner learns from the files; the controller runs in lockstep with the
MuJoCo sim at a novel drill pose and in the handover, where the drill is pushed towards
the arm. This is ``make demo`` with two demonstrations (both into box T1).
"""

import json

import pytest
from test_visualization import check_bag_draws_in_foxglove

from kp_promp.demonstration import load_demonstrations
from kp_promp.model import KPModel, learn
from kp_promp.ros.bag import bag_summary, read_messages
from kp_promp.ros.demo import run_demo


def check_logged_at_sim_stamps(bag) -> None:
    """In the order they were written (a recorder's receive order), the bag's joint states are logged at
    their header stamps and its /clock messages at their times, and neither goes back."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    with open(bag, "rb") as stream:
        written = [(channel.topic, message.log_time, decoded)
                   for _, channel, message, decoded in make_reader(stream, decoder_factories=[DecoderFactory()])
                   .iter_decoded_messages(topics=["/joint_states", "/clock"], log_time_order=False)]
    stamp = lambda time: time.sec * 10**9 + time.nanosec  # noqa: E731
    states = [(log, stamp(m.header.stamp)) for topic, log, m in written if topic == "/joint_states"]
    clocks = [(log, stamp(m.clock)) for topic, log, m in written if topic == "/clock"]
    assert len(states) > 1000 and clocks, bag
    assert all(log == header for log, header in states), f"{bag}: a joint state not logged at its stamp"
    for times in ([log for log, _ in states], [log for log, _ in clocks], [tick for _, tick in clocks]):
        assert times == sorted(times), f"{bag}: time went back"
    assert {log for log, _ in clocks} <= {tick for _, tick in clocks}, f"{bag}: a log time off the sim's clock"


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("e2e") / "demo"
    results = run_demo(out, teach_scenarios=("demo1", "demo3"), runs=("test1", "handover"), render=False,
                       components=1, tasks=("drill",))  # the in-process tasks: test_task_demo.py
    return out, {r.scenario: r for r in results}


@pytest.mark.timeout(900)
def test_teaching_through_the_services_writes_the_demonstrations(demo_run):
    out, _ = demo_run
    files = sorted((out / "demos").glob("demo_*.json"))
    assert [f.name for f in files] == ["demo_001.json", "demo_002.json"]
    for demo in load_demonstrations(files):
        assert len(demo.key_poses) == 5
        assert demo.gripper == ("open", "open", "closed", "closed", "open")
        # the grasp is where the drill was, the release over box T1 (x 0.18..0.42, y 0.33..0.57)
        grasp = demo.frames["drill"].inverse().apply(demo.key_positions[2])
        assert abs(grasp[0] - 0.02) < 0.02 and abs(grasp[1]) < 0.02 and abs(grasp[2] - 0.185) < 0.02
        assert 0.18 < demo.key_positions[4][0] < 0.42 and 0.33 < demo.key_positions[4][1] < 0.57
    events = [json.loads(m.data) for _, m, _ in read_messages(out / "bags" / "teaching.mcap", ["/kp_recorder/events"])]
    taught = [e["event"] for e in events if e["ok"]]
    assert taught == 2 * ["start_demo", *["insert_here"] * 5, "finish_demo"], taught
    # the rest: start_demo refused while the recorder had no joint state yet (the teacher retries)
    assert all(e["event"] == "start_demo" and "joint state" in e["message"] for e in events if not e["ok"]), events


@pytest.mark.timeout(900)
def test_published_model_is_the_one_the_cli_learns(demo_run):
    out, _ = demo_run
    published = KPModel.load(out / "model.json")
    again = learn(load_demonstrations(sorted((out / "demos").glob("demo_*.json"))), 0.15, 2.0, frames=["drill"])
    assert again.to_document() == published.to_document()


@pytest.mark.timeout(900)
def test_controller_picks_and_places_at_a_novel_pose_and_grasps_the_pushed_drill(demo_run):
    out, runs = demo_run
    summary = json.loads((out / "summary.json").read_text())
    assert {r["scenario"] for r in summary} == {"test1", "handover"}
    for run in summary:
        assert set(run) >= {"scenario", "grasp_success", "place_success", "duration_s", "effort",
                            "max_tracking_error_m", "mcap"}
    assert runs["test1"].grasp_success and runs["test1"].place_success, runs["test1"]
    assert runs["handover"].grasp_success, runs["handover"]
    for run in runs.values():
        assert run.max_tracking_error_m < 0.05
        counts = bag_summary(run.mcap).counts()
        assert counts["/effort_controller/commands"] > 1000 * run.duration_s * 0.99


@pytest.mark.timeout(900)
def test_every_bag_draws_in_foxglove(demo_run):
    """The bags of the demo hold /tf (the forward kinematics of their joint states), /tf_static, the URDF and the
    markers: the scene, the model (its key positions, mean path and tube) in the runs, the taught key positions."""
    out, runs = demo_run
    for run in runs.values():
        messages = check_bag_draws_in_foxglove(run.mcap)
        (_, markers), *_ = messages["/kp_viz/model"]
        assert {m.ns for m in markers.markers} >= {"key_positions", "mean_path", "tube_2sigma"}
        assert len(messages["/kp_viz/tracking_error"]) > 0.9 * len(messages["/kp_controller/reference"])
    teaching = check_bag_draws_in_foxglove(out / "bags" / "teaching.mcap")
    assert max(len([m for m in markers.markers if m.ns == "taught_keys"])
               for _, markers in teaching["/kp_viz/key_positions"]) == 5


@pytest.mark.timeout(900)
def test_every_bag_logs_at_the_header_stamps_on_the_sims_clock(demo_run):
    """One clock: in every bag the joint states are logged at their stamps, sim time; in the order they
    were written (the recorder's receive order) their times never go back, also over the teaching
    session's two resets of the sim and each run's reset."""
    out, runs = demo_run
    for bag in [out / "bags" / "teaching.mcap", *(run.mcap for run in runs.values())]:
        check_logged_at_sim_stamps(bag)
    events = [json.loads(m.data) for _, m, _ in read_messages(out / "bags" / "teaching.mcap", ["/kp_recorder/events"])]
    keys = [e["joint_state_stamp"] for e in events if e["event"] == "insert_here" and e["ok"]]
    assert len(keys) == 10 and keys == sorted(keys), "the key positions of the second demonstration came later"
