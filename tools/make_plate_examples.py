#!/usr/bin/env python3
"""Regenerate the bundled plate-pushing demonstrations ``kp_promp/data/plate_pushing/demo_00N.json``.

One demonstration for each plate position ``plate1``.. of :mod:`sim_bridge.plate_pushing` (38: four
sectors around the centre, :data:`~sim_bridge.plate_pushing.DEMO_SECTORS`), taught by the scripted
teacher through the MuJoCo physics without ROS (:func:`sim_bridge.plate_pushing.teach`), seeded by
its index (so ``--jobs`` changes nothing but the time); each stores the plate's x, y as its context.
Each must leave the plate within 3 cm of the centre, or the script stops.

    .venv/bin/python tools/make_plate_examples.py [--jobs 2]
"""

from __future__ import annotations

import argparse
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _teach(k: int):
    """Demonstration ``k`` (0-based) and how far it left the plate from the centre (m)."""
    from kp_promp.runtime import single_threaded_blas
    from sim_bridge.plate_pushing import PLATE_SCENARIO_NAMES, teach
    _blas = single_threaded_blas()  # noqa: F841
    return teach(PLATE_SCENARIO_NAMES[k], seed=k)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--jobs", type=int, default=1, help="teaching processes (default 1)")
    args = parser.parse_args(argv)
    if args.jobs < 1:
        parser.error("--jobs must be positive")
    from kp_promp.demonstration import Demonstration
    from kp_promp.documents import atomic_write_json
    from sim_bridge.plate_pushing import PLATE_SCENARIO_NAMES
    folder = ROOT / "kp_promp" / "data" / "plate_pushing"
    folder.mkdir(parents=True, exist_ok=True)
    indices = range(len(PLATE_SCENARIO_NAMES))
    with ProcessPoolExecutor(args.jobs) as pool:
        for k, (demonstration, distance) in zip(indices, pool.map(_teach, indices)):
            name = PLATE_SCENARIO_NAMES[k]
            if distance > 0.03:
                print(f"{name}: the teacher left the plate {1e3 * distance:.0f} mm from the centre; nothing written",
                      file=sys.stderr)
                return 1
            document = demonstration.to_document()
            Demonstration.from_document(document, name)  # valid, or stop here
            path = atomic_write_json(folder / f"demo_{k + 1:03d}.json", document)
            print(f"{path.relative_to(ROOT)}: {name}, plate at {demonstration.context.round(3).tolist()}, "
                  f"left {1e3 * distance:.0f} mm from the centre", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
