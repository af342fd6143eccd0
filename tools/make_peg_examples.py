#!/usr/bin/env python3
"""Regenerate the bundled peg-in-hole demonstrations ``kp_promp/data/peg_in_hole/demo_00N.json``.

Eight demonstrations from the start configurations ``peg1``..``peg8`` of
:mod:`sim_bridge.peg_in_hole`, taught by the scripted teacher through the MuJoCo physics without
ROS (:func:`sim_bridge.peg_in_hole.teach`), seeded. Each one must end with the peg inserted to
full depth and without touching the obstacle, or the script stops.

    .venv/bin/python tools/make_peg_examples.py
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    from kp_promp.demonstration import Demonstration
    from kp_promp.documents import atomic_write_json
    from kp_promp.runtime import single_threaded_blas
    from sim_bridge.peg_in_hole import PEG_DEMO_SCENARIOS, teach
    _blas = single_threaded_blas()  # noqa: F841
    folder = ROOT / "kp_promp" / "data" / "peg_in_hole"
    folder.mkdir(parents=True, exist_ok=True)
    for k, scenario in enumerate(PEG_DEMO_SCENARIOS):
        demonstration, status = teach(scenario.name, seed=k)
        if not status.inserted or status.obstacle_contacts or status.arm_obstacle_contacts:
            print(f"{scenario.name}: the teacher failed ({status}); nothing written", file=sys.stderr)
            return 1
        document = demonstration.to_document()
        Demonstration.from_document(document, scenario.name)  # valid, or stop here
        target = folder / f"demo_{k + 1:03d}.json"
        path = atomic_write_json(target, document)
        print(f"{path.relative_to(ROOT)}: {scenario.name}, {len(demonstration.key_poses)} key positions, "
              f"inserted {1e3 * status.depth:.1f} mm")
    return 0


if __name__ == "__main__":
    sys.exit(main())
