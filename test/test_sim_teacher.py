"""The scripted teacher, driving PandaScene through the physics without ROS."""

import dataclasses

import jsonschema
import numpy as np
import pytest

from kp_promp.robot import PandaModel
from msg_schemas import load_schema
from sim_bridge.sim import PandaScene
from sim_bridge.teacher import HandTeacher, TeachingStyle, teach_in_scene, teaching_plan


def teach(scenario: str = "demo1", seed: int = 0, style: TeachingStyle = TeachingStyle()):
    scene = PandaScene(scenario, seed=seed)
    result = teach_in_scene(scene, HandTeacher(teaching_plan(scene.scenario), style, seed=seed))
    return scene, result


@pytest.fixture(scope="module")
def demo1():
    return teach("demo1", seed=0)


def test_teacher_gives_five_key_positions_and_places_the_drill(demo1):
    scene, result = demo1
    keys = result.key_positions
    assert [k.gripper for k in keys] == ["open", "open", "closed", "closed", "open"]
    assert np.all(np.diff([k.stamp for k in keys]) > 0.5)
    plan = [w for w in teaching_plan(scene.scenario) if w.key]
    start, _ = PandaModel().forward_kinematics(scene.scenario.start_configuration)
    assert np.linalg.norm(keys[0].pose.position - start) < 0.005, "the first key is the start pose"
    for key, waypoint in zip(keys[1:], plan):
        error = np.linalg.norm(key.pose.position - waypoint.pose.position)
        assert 1e-4 < error < 0.02, f"{waypoint.name}: placed {error * 1e3:.1f} mm from the plan"
        angle = 2 * np.arccos(min(1.0, abs(float(key.pose.orientation @ waypoint.pose.orientation))))
        assert angle < 0.15
    assert scene.drill_status().box == scene.scenario.box


def test_teacher_moves_like_a_hand(demo1):
    _, result = demo1
    assert result.joint_positions.shape == (len(result.time), 9)
    dt = np.diff(result.time)
    speed = np.linalg.norm(np.diff(result.tcp_positions, axis=0), axis=1) / dt
    assert 0.08 < speed.max() < 0.4, "a person guides the arm at tenths of a metre per second"
    assert np.mean(speed < 0.005) > 0.15, "with pauses at the key positions"
    acceleration = np.diff(speed) / dt[1:]
    assert np.abs(acceleration).max() < 5.0, "and smoothly"


def test_demonstration_document_matches_the_schema(demo1):
    scene, result = demo1
    document = result.document()
    jsonschema.validate(document, load_schema("demonstration"))
    drill = scene.scenario.drill.position.tolist()
    assert document["frames"]["drill"]["position"] == pytest.approx(drill, abs=1e-3)


def test_teaching_is_reproducible_for_a_seed(demo1):
    _, first = demo1
    _, again = teach("demo1", seed=0)
    assert [k.pose.as_list() for k in again.key_positions] == [k.pose.as_list() for k in first.key_positions]
    assert np.array_equal(again.joint_positions, first.joint_positions)
    _, other = teach("demo1", seed=1)
    assert other.key_positions[2].pose.as_list() != first.key_positions[2].pose.as_list()
    assert other.time[-1] != first.time[-1]


def test_hesitations_make_a_slower_teacher():
    calm = dataclasses.replace(TeachingStyle(), hesitation_probability=0.0, correction_probability=0.0)
    hesitant = dataclasses.replace(calm, hesitation_probability=1.0, hesitation_duration=(1.0, 1.0))
    durations = [teach("demo1", seed=0, style=style)[1].time[-1] for style in (calm, hesitant)]
    assert durations[1] > durations[0] + 3.0  # 5 strokes, each with a pause of 1 s


def test_full_trajectory_teaching_inserts_no_key_positions():
    style = dataclasses.replace(TeachingStyle(), insert_keys=False)
    scene, result = teach("test2", seed=3, style=style)
    assert result.key_positions == []
    assert len(result.time) > 500
    assert scene.drill_status().box == scene.scenario.box


def test_style_refuses_bad_values():
    with pytest.raises(ValueError):
        TeachingStyle(speed=-0.1)
    with pytest.raises(ValueError):
        TeachingStyle(dwell=(1.0, 0.5))
    with pytest.raises(ValueError):
        TeachingStyle(hesitation_probability=1.5)
