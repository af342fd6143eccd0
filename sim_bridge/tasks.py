"""The sim's task scenes: which scene a scenario name runs in.

Each task has a module with its constants, presets and scene class (the drill pick-and-place:
:mod:`sim_bridge.scenarios` and :class:`~sim_bridge.sim.PandaScene`; peg-in-hole:
:mod:`sim_bridge.peg_in_hole`; plate pushing: :mod:`sim_bridge.plate_pushing`); the sim node's
``scenario`` parameter takes a name of any of them (:data:`ALL_SCENARIO_NAMES`) and builds the
task's scene.
"""

from __future__ import annotations

from sim_bridge.peg_in_hole import PEG_SCENARIO_NAMES, PegInHoleScene
from sim_bridge.plate_pushing import PLATE_SCENARIO_NAMES, PlatePushingScene
from sim_bridge.scenarios import SCENARIO_NAMES
from sim_bridge.sim import PandaScene

__all__ = ["ALL_SCENARIO_NAMES", "TASKS", "scene_class", "task_of"]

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
