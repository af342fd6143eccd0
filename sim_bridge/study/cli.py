"""The paper's user study (section V), with simulated participants: ``kp-promp study``.

:func:`main` runs the study (:func:`~sim_bridge.study.runner.run_study`), or reads the results of
an earlier run, and writes the report (:func:`~sim_bridge.study.report.write_report`).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

from kp_promp.documents import read_json
from sim_bridge.study.protocol import StudyConfig
from sim_bridge.study.report import write_report
from sim_bridge.study.runner import run_study

__all__ = ["main"]


def main(argv: Sequence[str] | None = None) -> int:
    """``kp-promp study [--quick] -o DIR``: run the simulated study and write its report."""
    parser = argparse.ArgumentParser(prog="kp-promp study", description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", type=Path, required=True, help="folder for report.md, PNGs, results.json")
    parser.add_argument("--quick", action="store_true",
                        help="1 participant per method, the models of 4 and of all demonstrations, tests test1 and "
                             "handover (minutes instead of half an hour)")
    parser.add_argument("--seed", type=int, default=StudyConfig.seed,
                        help="study seed (participants, teaching, camera)")
    parser.add_argument("--workers", type=int, default=StudyConfig.workers, help="worker processes")
    parser.add_argument("--from-results", type=Path, metavar="JSON",
                        help="do not run anything: write the report again from a results.json of an earlier run")
    args = parser.parse_args(argv)
    if args.from_results is not None:
        try:
            results = read_json(args.from_results)
        except ValueError as error:  # names the file
            print(f"kp-promp study: error: {error}", file=sys.stderr)
            return 2
    else:
        config = StudyConfig.quick(args.seed, args.workers) if args.quick else StudyConfig(seed=args.seed,
                                                                                           workers=args.workers)
        results = run_study(config)
        results["config"]["quick"] = args.quick
    written = write_report(results, args.output)
    print(json.dumps({"written": [str(p) for p in written], "total_s": round(results["timing"]["total_s"], 1)},
                     indent=2))
    return 0
