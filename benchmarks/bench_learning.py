"""Benchmark: the whole learning phase (timing + distributions + frames + orientations).

8 pick-and-place demonstrations (5 key positions, drill and base frames, 0.15 m/s,
2 m/s^2), as in the paper's user study, which reports 4.6 s for this phase. Prints the
median and maximum wall time over repeats and the ratio to the paper's figure.

Run: ``.venv/bin/python benchmarks/bench_learning.py``
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))

from synthetic import demo_set  # noqa: E402

from kp_promp.model import learn  # noqa: E402
from kp_promp.runtime import single_threaded_blas  # noqa: E402

PAPER_SECONDS = 4.6
REPEATS = 20


def main() -> None:
    _blas = single_threaded_blas()  # noqa: F841
    sets = [demo_set(seed, 8) for seed in range(REPEATS)]
    learn(sets[0], 0.15, 2.0)  # warm-up: imports, caches
    times = []
    for demos in sets:
        start = time.perf_counter()
        learn(demos, 0.15, 2.0)
        times.append(time.perf_counter() - start)
    median = float(np.median(times))
    print(f"learning phase, 8 demonstrations, {REPEATS} demo sets: median {median * 1e3:.1f} ms, "
          f"max {max(times) * 1e3:.1f} ms; paper {PAPER_SECONDS:.1f} s -> {PAPER_SECONDS / median:.0f}x faster")


if __name__ == "__main__":
    main()
