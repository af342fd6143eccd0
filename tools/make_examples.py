#!/usr/bin/env python3
"""Regenerate the bundled example demonstrations ``kp_promp/data/examples/demo_00N.json``.

Eight pick-and-place demonstrations at the 8 demonstration drill poses of the paper's
Fig. 4 layout (``sim_bridge.scenarios``: pick locations on the right, the two boxes on the
left, which the presets alternate), taught by the scripted teacher through the MuJoCo
physics without ROS (``sim_bridge.teacher.teach_in_scene``), seeded.

    .venv/bin/python tools/make_examples.py
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    from kp_promp.demonstration import Demonstration
    from kp_promp.documents import atomic_write_json
    from kp_promp.runtime import single_threaded_blas
    from sim_bridge.scenarios import DEMO_SCENARIOS
    from sim_bridge.sim import PandaScene
    from sim_bridge.teacher import HandTeacher, TeachingStyle, teach_in_scene, teaching_plan
    _blas = single_threaded_blas()  # noqa: F841
    folder = ROOT / "kp_promp" / "data" / "examples"
    folder.mkdir(parents=True, exist_ok=True)
    for k, scenario in enumerate(DEMO_SCENARIOS):
        scene = PandaScene(scenario.name, seed=k)
        result = teach_in_scene(scene, HandTeacher(teaching_plan(scene.scenario), TeachingStyle(), seed=k))
        document = result.document()
        Demonstration.from_document(document, scenario.name)  # valid, or stop here
        path = atomic_write_json(folder / f"demo_{k + 1:03d}.json", document)
        print(f"{path.relative_to(ROOT)}: {scenario.name}, drill ended in {scene.drill_status().box}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
