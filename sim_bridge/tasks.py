"""The sim's task scenes, and how the scripted teacher teaches them: which task a scenario name is.

Each task has a module with its constants, presets and scene class (the drill pick-and-place:
:mod:`sim_bridge.scenarios` and :class:`~sim_bridge.sim.PandaScene`; peg-in-hole:
:mod:`sim_bridge.peg_in_hole`; plate pushing: :mod:`sim_bridge.plate_pushing`); the sim node's
``scenario`` parameter takes a name of any of them (:data:`ALL_SCENARIO_NAMES`) and builds the
task's scene.

Each task also has its teaching script (:data:`TEACHING_SCRIPTS`): the plan of waypoints the
scripted teacher (:class:`~sim_bridge.teacher.HandTeacher`) shows in a scenario, from the task's
module, and the person's style (the drill's teachers, or the expert's of peg-in-hole and plate
pushing). The in-process teachers (``teach`` of each task module) and the ``sim_teacher`` node
(:mod:`sim_bridge.teacher_node`) use the same plans and styles.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from sim_bridge import peg_in_hole, plate_pushing, teacher
from sim_bridge.peg_in_hole import PEG_SCENARIO_NAMES, PEG_STYLE, PegInHoleScene, make_peg_scenario
from sim_bridge.plate_pushing import PLATE_SCENARIO_NAMES, PLATE_STYLE, PlatePushingScene, make_plate_scenario
from sim_bridge.scenarios import SCENARIO_NAMES, Scenario, make_scenario
from sim_bridge.sim import PandaScene
from sim_bridge.teacher import TeachingStyle, Waypoint

__all__ = ["ALL_SCENARIO_NAMES", "TASKS", "TEACHING_SCRIPTS", "TeachingScript", "make_task_scenario", "scene_class",
           "task_of", "teaching_script"]

#: Task name -> (its scenario names, its scene class).
TASKS: dict[str, tuple[tuple[str, ...], type[PandaScene]]] = {
    PandaScene.task: (SCENARIO_NAMES, PandaScene),
    PegInHoleScene.task: (PEG_SCENARIO_NAMES, PegInHoleScene),
    PlatePushingScene.task: (PLATE_SCENARIO_NAMES, PlatePushingScene),
}
ALL_SCENARIO_NAMES: tuple[str, ...] = tuple(name for names, _ in TASKS.values() for name in names)


def task_of(scenario: str) -> str:
    """The task whose preset ``scenario`` is; ``ValueError`` for an unknown name."""
    for task, (names, _) in TASKS.items():
        if scenario in names:
            return task
    raise ValueError(f"scenario: unknown {scenario!r}; expected one of {', '.join(ALL_SCENARIO_NAMES)}")


def scene_class(scenario: str) -> type[PandaScene]:
    """The scene class that runs ``scenario``."""
    return TASKS[task_of(scenario)][1]


#: Task name -> the preset of one of its scenario names, given the sim's seed (the drill's ``random``).
_MAKE_SCENARIO: dict[str, Callable[[str, int], Scenario]] = {
    PandaScene.task: make_scenario, PegInHoleScene.task: make_peg_scenario, PlatePushingScene.task: make_plate_scenario}


def make_task_scenario(name: str, seed: int = 0) -> Scenario:
    """The preset ``name`` of any task (``seed``: the sim's, which draws the drill's ``random``)."""
    return _MAKE_SCENARIO[task_of(name)](name, seed)


@dataclass(frozen=True)
class TeachingScript:
    """How the scripted teacher teaches a task.

    Attributes
    ----------
    plan : callable
        A scenario of the task -> the waypoints to show after the start pose.
    style : TeachingStyle
        The person who teaches it.
    """

    plan: Callable[[Scenario], list[Waypoint]]
    style: TeachingStyle


def _peg_plan(scenario: Scenario) -> list[Waypoint]:
    """The peg-in-hole plan: the same from every start (the hole and the obstacle are fixed)."""
    return peg_in_hole.teaching_plan()


def _plate_plan(scenario: plate_pushing.PlateScenario) -> list[Waypoint]:
    """The plate-pushing plan for the scenario's plate, where the sim puts it at the reset."""
    return plate_pushing.teaching_plan(scenario.plate)


#: Task name -> its teaching script; every task of :data:`TASKS` has one.
TEACHING_SCRIPTS: dict[str, TeachingScript] = {
    PandaScene.task: TeachingScript(teacher.teaching_plan, TeachingStyle()),
    PegInHoleScene.task: TeachingScript(_peg_plan, PEG_STYLE),
    PlatePushingScene.task: TeachingScript(_plate_plan, PLATE_STYLE),
}


def teaching_script(scenario: str) -> TeachingScript:
    """The script that teaches the task of ``scenario``; ``ValueError`` for an unknown name."""
    return TEACHING_SCRIPTS[task_of(scenario)]
