"""``sim_teacher`` teaches peg-in-hole and plate pushing through ``kp_recorder``, over real DDS.

sim_bridge (lockstep), kp_recorder and sim_teacher run as separate processes, one demonstration
per task. The teacher runs the task's script (:data:`sim_bridge.tasks.TEACHING_SCRIPTS`) with the
seed of a bundled example of the same scenario, so it aims at the same key positions as the
in-process teacher that wrote it (``tools/make_peg_examples.py``, ``tools/make_plate_examples.py``):
the recorded keys must be within :data:`KEY_TOLERANCE` of the example's. Each task's recorder and
sim have names of their own, so that no endpoint of the other test's processes lingering in
discovery can answer the teacher.
"""

import subprocess
from dataclasses import asdict, replace
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import PoseArray
from ros_testing import VENV_BIN
from test_recorder_command import Events

from kp_promp import quaternion as quat
from kp_promp.demonstration import Demonstration
from kp_promp.ros.common import LATCHED
from sim_bridge.peg_in_hole import PEG_STYLE
from sim_bridge.plate_pushing import CONTEXT_NAMES, PLATE_SCENARIO_NAMES, make_plate_scenario
from sim_bridge.tasks import TASKS, TEACHING_SCRIPTS
from sim_bridge.teacher import TeachingStyle
from sim_bridge.teacher_node import task_style

DATA = Path(__file__).parents[1] / "kp_promp" / "data"
#: Position (m) and angle (rad) within which a key taught through the recorder matches the bundled
#: example's. Both teachers aim at the same goal; each settles within the style's 1.5 mm of it, and
#: the hand's drift (1 mm standard deviation, slow) and tremor move it during the wait before
#: "insert here": 1.5 + 1.5 mm plus 3 standard deviations of the difference of two drifts
#: (3 x 1.4 mm) is 7 mm. The orientation is not waited for: the arm's joint friction against the hand's
#: 60 Nm/rad leaves each key 0.005-0.02 rad off its goal (measured for both teachers), so two keys differ
#: by up to 0.04 rad.
KEY_TOLERANCE = (0.007, 0.04)
#: The recorded context is the plate's true pose (``plate/pose``) at the first key position; the plate
#: rests where the reset put it until the push, on the table's contact (micrometres).
CONTEXT_TOLERANCE = 1e-4
#: Teaching is faster than the experts' 0.10 m/s with shorter waits; the draws that place the keys
#: are the same (:mod:`sim_bridge.teacher_node`).
FAST = ("-p", "style.speed:=0.2", "-p", "style.dwell:=[0.2, 0.4]")


def teach(ros, launch, tmp_path, task, scenario, seed, *recorder_args) -> tuple[Demonstration, Events]:
    """One demonstration of ``scenario`` taught by sim_teacher (``seed``) through its own recorder."""
    recorder, sim = f"recorder_{task}", f"sim_{task}"
    launch("sim_bridge", "--ros-args", "-r", f"__node:={sim}", "-p", "mode:=lockstep", "-p", f"scenario:={scenario}")
    launch("kp_recorder", "--ros-args", "-r", f"__node:={recorder}", "-p", f"demo_dir:={tmp_path}",
           "-p", "frames:=['']", *recorder_args)
    events = Events(ros, f"/{recorder}/events")
    keys = []  # the recorder's latched key positions: its services are up
    ros.node.create_subscription(PoseArray, f"/{recorder}/key_positions", keys.append, LATCHED)
    assert ros.spin_until(lambda: keys, 30)
    teacher = launch("sim_teacher", "--ros-args", "-p", f"scenarios:=[{scenario}]", "-p", f"seed:={seed}",
                     "-p", f"scenario_seed:={seed}", "-p", f"recorder:={recorder}", "-p", f"sim_node:={sim}",
                     "-p", "service_timeout:=30.0", *FAST)
    # 300 s: a hang guard (one demonstration is 15-25 s of sim time, run at about real time)
    assert ros.spin_until(lambda: events.of("finish_demo"), 300), teacher.output()
    assert events.of("finish_demo")[-1]["ok"], events.items[-1]
    assert ros.spin_until(lambda: teacher.popen.poll() is not None, 20) and teacher.popen.returncode == 0
    return Demonstration.load(tmp_path / "demo_001.json"), events


def example(folder: str, index: int) -> Demonstration:
    """The bundled example ``index`` (0-based) of ``folder``: taught in-process with seed ``index``."""
    return Demonstration.load(DATA / folder / f"demo_{index + 1:03d}.json")


def assert_keys_match(taught: Demonstration, bundled: Demonstration) -> None:
    assert len(taught.key_poses) == len(bundled.key_poses)
    distances = np.linalg.norm(taught.key_positions - bundled.key_positions, axis=1)
    angles = [np.linalg.norm(quat.relative_rotvec(a, b))
              for a, b in zip(taught.key_orientations, bundled.key_orientations)]
    print(f"keys from the bundled example's: {np.round(1e3 * distances, 2).tolist()} mm, "
          f"{np.round(angles, 4).tolist()} rad")
    assert distances.max() < KEY_TOLERANCE[0] and max(angles) < KEY_TOLERANCE[1], (distances, angles)
    assert taught.gripper == bundled.gripper


def stops(demonstration: Demonstration) -> list[int]:
    """Indices k of the key positions whose pose is the previous one's (k - 1, k: a stop)."""
    poses = [k.pose.as_list() for k in demonstration.key_poses]
    return [k for k in range(1, len(poses)) if poses[k] == poses[k - 1]]


def test_teacher_teaches_peg_in_hole_through_the_recorder(ros, launch, tmp_path):
    demo, events = teach(ros, launch, tmp_path, "peg_in_hole", "peg1", 0)
    assert [e["event"] for e in events.items if e["ok"]] == ["start_demo"] + ["insert_here"] * 5 + ["finish_demo"]
    assert demo.frames == {} and demo.context.size == 0 and demo.context_names == ()
    assert stops(demo) == [3], "above the hole twice without moving: a stop"
    assert "a stop" in events.of("insert_here")[3]["message"]
    assert_keys_match(demo, example("peg_in_hole", 0))


def test_teacher_teaches_plate_pushing_with_its_context(ros, launch, tmp_path):
    index = 4  # plate5: (0.55, -0.21), on the near side
    scenario = PLATE_SCENARIO_NAMES[index]
    bundled = example("plate_pushing", index)
    plate = np.array(make_plate_scenario(scenario).plate)
    assert np.array_equal(bundled.context, plate), f"the bundled demo_{index + 1:03d}.json is not {scenario}'s"
    demo, events = teach(ros, launch, tmp_path, "plate_pushing", scenario, index,
                         "-p", f"context:=[{', '.join(CONTEXT_NAMES)}]")
    assert demo.context_names == CONTEXT_NAMES and demo.frames == {}
    print(f"context {demo.context.tolist()}, the plate at the reset {plate.tolist()}")
    assert np.abs(demo.context - plate).max() < CONTEXT_TOLERANCE
    assert stops(demo) == [2, 4, 6], "above behind the plate, behind it and at the push's end: stops"
    assert_keys_match(demo, bundled)


def test_every_task_has_a_teaching_script():
    """The node teaches any scenario of the sim: a task added without a script fails here, not in a session."""
    assert set(TEACHING_SCRIPTS) == set(TASKS)


@pytest.mark.parametrize("scenarios, message", [
    ("[peg1, nowhere, plate2]", "scenarios: scenario: unknown 'nowhere'"),
    ("[]", "scenarios: name at least one scenario"),
])
def test_teacher_refuses_unknown_scenarios(scenarios, message):
    result = subprocess.run([str(VENV_BIN / "sim_teacher"), "--ros-args", "-p", f"scenarios:={scenarios}"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 2, result.stderr
    assert message in result.stderr and "Traceback" not in result.stderr


def test_a_task_keeps_its_style_where_the_parameters_keep_the_drills_defaults():
    values = asdict(TeachingStyle())  # what the style.* parameters hold by default
    assert task_style(PEG_STYLE, values) == PEG_STYLE
    assert task_style(TeachingStyle(), values) == TeachingStyle()
    faster = task_style(PEG_STYLE, {**values, "speed": 0.2, "dwell": (0.2, 0.4)})
    assert faster == replace(PEG_STYLE, speed=0.2, dwell=(0.2, 0.4))
    assert faster.rotational_stiffness == 60.0, "the expert's stiff hand stays"
    with pytest.raises(ValueError, match="speed"):
        task_style(PEG_STYLE, {**values, "speed": -1.0})
