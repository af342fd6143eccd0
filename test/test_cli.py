"""``kp-promp`` as users run it: the installed console script, JSON out, errors as exit code 2."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from synthetic import GRASP_IN_DRILL, demo_set, drill_pose

from kp_promp import time_optimal_durations

CLI = str(Path(sys.executable).parent / "kp-promp")


def run(*args, check=True):
    result = subprocess.run([CLI, *map(str, args)], capture_output=True, text=True, timeout=120)
    if check:
        assert result.returncode == 0, result.stderr
    return result


@pytest.fixture(scope="module")
def demo_files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("demos")
    paths = []
    for k, demo in enumerate(demo_set(1, 6, noise=0.0, orientation_noise=0.0)):
        paths.append(demo.save(folder / f"demo_{k + 1:03d}.json"))
    return paths


@pytest.fixture(scope="module")
def model_of_three(demo_files, tmp_path_factory):
    """A model learned by the CLI from the first three demonstrations (only read by the tests)."""
    model = tmp_path_factory.mktemp("model") / "model.json"
    run("learn", *demo_files[:3], "-o", model, "--v-max", "0.15", "--a-max", "2")
    return model


def test_timing_prints_durations_and_total(tmp_path):
    keys = [[0.45, 0.0, 0.45], [0.55, -0.25, 0.2], [0.55, -0.25, 0.08], [0.45, 0.3, 0.3]]
    path = tmp_path / "keys.json"
    path.write_text(json.dumps(keys))
    out = json.loads(run("timing", path, "--v-max", "0.15", "--a-max", "2").stdout)
    np.testing.assert_allclose(out["durations"], time_optimal_durations(keys, 0.15, 2.0), rtol=1e-12)
    assert out["total_time"] == pytest.approx(sum(out["durations"]))


def test_timing_of_demonstration_files_gives_a_common_timing(demo_files):
    out = json.loads(run("timing", *demo_files[:3], "--v-max", "0.15", "--a-max", "2").stdout)
    per_demo = np.array([d["durations"] for d in out["demonstrations"]])
    assert np.all(np.array(out["common"]["durations"]) >= per_demo.max(axis=0) - 1e-12)


def test_learn_info_predict_plot(demo_files, tmp_path):
    model = tmp_path / "model.json"
    out = json.loads(run("learn", *demo_files, "-o", model, "--v-max", "0.15", "--a-max", "2").stdout)
    assert out["frames"] == ["base", "drill"] and model.is_file()
    info = run("info", model).stdout
    assert "5 key positions, 6 demonstrations" in info and "frames: base, drill" in info
    assert out["rest_knots"] == [3] and "rests at key positions [3]" in info  # the grasp closes the gripper
    passing = tmp_path / "passing.json"
    out_passing = json.loads(run("learn", *demo_files, "-o", passing, "--v-max", "0.15", "--a-max", "2",
                                 "--no-rest-at-gripper-actions").stdout)
    assert out_passing["rest_knots"] == [] and "rests at" not in run("info", passing).stdout
    assert out_passing["total_time"] < out["total_time"]  # passing through the grasp is faster
    drill = drill_pose(0.55, -0.35, 0.4)
    pose = ",".join(map(str, [*drill.position, *drill.orientation]))
    predicted = json.loads(run("predict", model, "--frame", f"drill={pose}").stdout)
    grasp = np.array(predicted["key_positions"][2]["position"])
    assert np.linalg.norm(grasp - drill.apply(GRASP_IN_DRILL)) < 1e-3
    assert np.array(predicted["key_positions"][2]["position_covariance"]).shape == (3, 3)
    figure = tmp_path / "model.png"
    run("plot", model, "--drill-pose", pose, "-o", figure)
    assert figure.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    basis = tmp_path / "basis.png"
    written = json.loads(run("plot-basis", "--demo", demo_files[0], "-o", basis).stdout)["written"]
    assert all(Path(p).read_bytes()[:4] == b"\x89PNG" for p in written) and len(written) == 2


@pytest.mark.parametrize("args, message", [
    (["timing", "/nonexistent.json", "--v-max", "1", "--a-max", "1"], "cannot read"),
    (["timing", "{keys}", "--v-max", "0", "--a-max", "1"], "v_max: limits must be positive"),
    (["timing", "{keys}", "--v-max", "1,2", "--a-max", "1"], "one per axis"),
    (["predict", "{model}"], "needs the pose of \\['drill'\\]"),
    (["predict", "{model}", "--frame", "drill=0,0,0,0,0,0,3"], "not a unit quaternion"),
    (["info", "{keys}"], r"keys.json: \$: .* is not of type 'object'"),
])
def test_bad_input_is_one_clear_line(model_of_three, tmp_path, args, message):
    keys = tmp_path / "keys.json"
    keys.write_text("[[0, 0, 0], [0.1, 0, 0]]")
    result = run(*[a.format(keys=keys, model=model_of_three) for a in args], check=False)
    assert result.returncode == 2
    assert "Traceback" not in result.stderr
    assert re.search(message, result.stderr), result.stderr


@pytest.mark.parametrize("name", ["bringup", "study"])
def test_an_application_is_a_command_and_a_script_of_its_own(name):
    through_cli = run(name, "--help").stdout
    own = subprocess.run([f"{CLI}-{name}", "--help"], capture_output=True, text=True, timeout=120)
    assert own.returncode == 0, own.stderr
    assert own.stdout == through_cli and through_cli.startswith(f"usage: kp-promp {name}")


def test_help_lists_the_applications_and_unknown_commands_are_refused():
    listing = run("--help").stdout
    assert re.search(r"bringup +application kp_promp\.ros\.bringup:main", listing), listing
    assert re.search(r"study +application sim_bridge\.study:main", listing), listing
    result = run("stduy", check=False)
    assert result.returncode == 2 and "invalid choice: 'stduy'" in result.stderr and "study" in result.stderr


def test_a_core_command_does_not_read_the_applications(monkeypatch, tmp_path, capsys):
    from kp_promp import cli

    def unreadable():
        raise AssertionError("read the application entry points")

    monkeypatch.setattr(cli, "applications", unreadable)
    path = tmp_path / "keys.json"
    path.write_text("[[0, 0, 0], [0.3, 0, 0]]")
    assert cli.main(["timing", str(path), "--v-max", "0.15", "--a-max", "2"]) == 0
    assert json.loads(capsys.readouterr().out)["total_time"] == pytest.approx(3.0)
