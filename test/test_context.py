"""The task context as named object-pose components (eq. 4-5) and the component activation (section III-B)."""

import json

import numpy as np
import pytest
from synthetic import (MODE_BOXES, MODE_STARTS, PLATE_CONTEXT, PUSH_OFFSETS, plate_demo_set, plate_pushing,
                       two_mode_demo_set)

from kp_promp.context import context_objects, context_values, parse_context_names
from kp_promp.demonstration import Demonstration, load_demonstrations
from kp_promp.frames import ComponentActivation
from kp_promp.model import KPModel, learn
from kp_promp.robot import PandaModel
from kp_promp.transforms import Pose

V_MAX, A_MAX = 0.15, 2.0


def test_context_names_are_parsed_and_bad_ones_refused():
    assert parse_context_names(["plate.x", "plate.y", "drill.z"]) == (("plate", "x"), ("plate", "y"), ("drill", "z"))
    assert context_objects(["plate.x", "drill.z", "plate.y"]) == ("plate", "drill")
    for bad, message in [(["plate.w"], "unknown field 'w'"), (["plate.yaw"], "unknown field 'yaw'"),
                         (["plate"], "expected '<object>.<field>'"), (["a.b.x"], "expected '<object>.<field>'"),
                         (["1plate.x"], "not an object name"), (["plate.x", "plate.x"], "named twice")]:
        with pytest.raises(ValueError, match=message):
            parse_context_names(bad)


def test_context_values_come_from_the_poses_and_refuse_missing_ones():
    poses = {"plate": Pose(np.array([0.5, -0.1, 0.02]), np.array([0.0, 0.0, 0.0, 1.0]))}
    np.testing.assert_array_equal(context_values(["plate.y", "plate.x", "plate.z"], poses), [-0.1, 0.5, 0.02])
    with pytest.raises(ValueError, match="no pose of 'box'"):
        context_values(["box.x"], poses)


def test_key_positions_move_with_the_plate_as_the_learned_regression_says():
    """Two plate positions, one model: the key positions follow the plate (eq. 5), the start does not."""
    model = learn(plate_demo_set(3), V_MAX, A_MAX)
    assert model.context_names == PLATE_CONTEXT and model.context_dim == 2
    # the learned regression of the key positions on s: B = Sigma_ws Sigma_ss^-1 (eq. 5)
    joint = model.components["base"][0].weights
    keys, ctx = np.arange(15), model._context_index
    slope = joint.covariance[np.ix_(keys, ctx)] @ np.linalg.inv(joint.covariance[np.ix_(ctx, ctx)])
    # the demonstrations move keys 2-5 rigidly with the plate: the slope of x and y on (plate x, y) is I,
    # up to the context prior (1 mm on ~6-12 cm of spread: relative error ~1e-3) and isotropy
    for k in range(1, 5):
        np.testing.assert_allclose(slope[3 * k:3 * k + 2], np.eye(2), atol=5e-3)
    np.testing.assert_allclose(slope[:3], 0.0, atol=5e-3)  # the start does not depend on the plate
    s1, s2 = np.array([0.45, -0.15]), np.array([0.58, 0.12])
    p1 = np.array([k["position"] for k in model.predict({}, s1)["key_positions"]])
    p2 = np.array([k["position"] for k in model.predict({}, s2)["key_positions"]])
    np.testing.assert_allclose(p2 - p1, (slope @ (s2 - s1)).reshape(5, 3), atol=1e-9)
    # in numbers: a plate moved by (13, 27) cm moves the push by (13, 27, 0) cm to within 1.5 mm
    np.testing.assert_allclose(p2[3] - p1[3], [0.13, 0.27, 0.0], atol=1.5e-3)
    np.testing.assert_allclose(p2[3], [s2[0], s2[1], 0.0] + PUSH_OFFSETS[2], atol=1.5e-3)
    assert np.linalg.norm(p2[0] - p1[0]) < 1.5e-3


def test_context_names_survive_the_document_and_bad_ones_are_refused():
    model = learn(plate_demo_set(3), V_MAX, A_MAX)
    again = KPModel.from_json(model.to_json())
    assert again.context_names == PLATE_CONTEXT
    document = json.loads(model.to_json())
    document["context_names"] = ["plate.x"]
    with pytest.raises(ValueError, match="context_names: 1 names for context_dim 2"):
        KPModel.from_document(document, "m.json")
    document["context_names"] = ["plate.x", "plate.w"]
    with pytest.raises(ValueError, match="m.json.*context_names"):
        KPModel.from_document(document, "m.json")


def test_demonstration_sets_with_other_context_names_or_dimension_are_refused_by_file(tmp_path):
    paths = []
    for k, demo in enumerate(plate_demo_set(3, 3)):
        paths.append(demo.save(tmp_path / f"demo_{k:03d}.json"))
    assert load_demonstrations(paths)[0].context_names == PLATE_CONTEXT
    other = plate_pushing((0.5, 0.0))
    Demonstration(other.key_poses, {}, other.context, source="x", context_names=("plate.x", "plate.z")).save(
        tmp_path / "demo_009.json")
    with pytest.raises(ValueError, match=r"demo_009.json: context components \['plate.x', 'plate.z'\] differ"):
        load_demonstrations([*paths, tmp_path / "demo_009.json"])
    Demonstration(other.key_poses, {}, np.array([0.5]), source="x", context_names=("plate.x",)).save(
        tmp_path / "demo_010.json")
    with pytest.raises(ValueError, match="demo_010.json: context has 1 values"):
        load_demonstrations([*paths, tmp_path / "demo_010.json"])
    document = json.loads((tmp_path / "demo_010.json").read_text())
    document["context_names"] = ["plate.x", "plate.y"]
    (tmp_path / "demo_011.json").write_text(json.dumps(document))
    with pytest.raises(ValueError, match="demo_011.json: context_names: 2 names for 1 context values"):
        Demonstration.load(tmp_path / "demo_011.json")
    (tmp_path / "demo_012.json").write_text(json.dumps(document).replace("0.5]", "NaN]"))
    with pytest.raises(ValueError, match="demo_012.json"):
        Demonstration.load(tmp_path / "demo_012.json")


def test_a_nan_context_is_refused():
    model = learn(plate_demo_set(3), V_MAX, A_MAX)
    with pytest.raises(ValueError, match="context"):
        model.weight_distribution({}, [np.nan, 0.0])
    with pytest.raises(ValueError, match="context"):
        model.component_weights([0.5, np.inf])
    with pytest.raises(ValueError, match="start position"):
        model.component_weights([0.5, 0.0], start=[np.nan, 0.0, 0.4])


def test_the_start_configuration_alone_selects_the_right_box():
    """Section III-B: the component whose demonstrations explain the start state is the one that runs.

    5 demonstrations of mode 0 and 3 of mode 1: the prior alone would always pick mode 0.
    Seeded: 40 unseen start configurations, 20 per mode, each perturbed by 0.03 rad per joint.
    """
    model = learn(two_mode_demo_set(11), V_MAX, A_MAX, components=2)
    robot, rng = PandaModel(), np.random.default_rng(12)
    release = np.array([model.components["base"][c].weights.mean[12:15] for c in range(2)])
    box_of = [int(np.argmin(np.linalg.norm(release - box, axis=1))) for box in MODE_BOXES]
    assert sorted(box_of) == [0, 1] and np.argmax(model.mixture_weights) == box_of[0]
    for mode in (0, 1):
        for _ in range(20):
            q = MODE_STARTS[mode] + rng.normal(scale=0.03, size=7)
            r = model.component_weights(None, robot.forward_kinematics(q)[0])
            assert np.argmax(r) == box_of[mode] and r.max() > 0.99, (mode, r)
    # without the start state: the prior, the majority's box
    np.testing.assert_array_equal(model.component_weights(None), model.mixture_weights)


def test_activation_keeps_its_component_and_never_flips_back():
    activation = ComponentActivation(switch_ratio=20.0)
    assert activation.update([0.6, 0.4]) == 0
    assert activation.update([0.2, 0.8]) == 0  # 4 times as responsible: within the hysteresis band
    assert activation.update([0.04, 0.96]) == 1  # 24 times: switched
    assert activation.update([0.999, 0.001]) == 1  # never back within one motion
    assert ComponentActivation().update([0.999, 0.001]) == 0  # a new motion chooses afresh
    with pytest.raises(ValueError, match="switch_ratio"):
        ComponentActivation(switch_ratio=0.5)
    with pytest.raises(ValueError, match="responsibilities"):
        ComponentActivation().update([np.nan, 1.0])
