#!/usr/bin/env python3
"""Regenerate the bundled plate-pushing demonstrations ``kp_promp/data/plate_pushing/demo_00N.json``.

Twelve demonstrations for the plate positions ``plate1``..``plate12`` of :mod:`sim_bridge.plate_pushing`,
taught by the scripted teacher through the MuJoCo physics without ROS
(:func:`sim_bridge.plate_pushing.teach`), seeded; each stores the plate's x, y as its context. Each
must leave the plate within 3 cm of the centre, or the script stops.

    .venv/bin/python tools/make_plate_examples.py
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    from kp_promp.demonstration import Demonstration
    from kp_promp.documents import atomic_write_json
    from kp_promp.runtime import single_threaded_blas
    from sim_bridge.plate_pushing import PLATE_SCENARIO_NAMES, teach
    _blas = single_threaded_blas()  # noqa: F841
    folder = ROOT / "kp_promp" / "data" / "plate_pushing"
    folder.mkdir(parents=True, exist_ok=True)
    for k, name in enumerate(PLATE_SCENARIO_NAMES):
        demonstration, distance = teach(name, seed=k)
        if distance > 0.03:
            print(f"{name}: the teacher left the plate {1e3 * distance:.0f} mm from the centre; nothing written",
                  file=sys.stderr)
            return 1
        document = demonstration.to_document()
        Demonstration.from_document(document, name)  # valid, or stop here
        path = atomic_write_json(folder / f"demo_{k + 1:03d}.json", document)
        print(f"{path.relative_to(ROOT)}: {name}, plate at {demonstration.context.round(3).tolist()}, "
              f"left {1e3 * distance:.0f} mm from the centre")
    return 0


if __name__ == "__main__":
    sys.exit(main())
