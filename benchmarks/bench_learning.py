"""Benchmark: the whole learning phase (timing + distributions + frames + orientations).

The 8 bundled pick-and-place demonstrations (taught in the sim at the drill poses of the
paper's Fig. 4; 5 key positions, base and drill frames, 0.15 m/s, 2 m/s^2), as in the
paper's user study, which reports 4.6 s for this phase. With one and with two mixture
components (the demonstrations alternate the two boxes). Prints the median and maximum
wall time over repeats and the ratio to the paper's figure.

Run: ``.venv/bin/python benchmarks/bench_learning.py``
"""

from __future__ import annotations

import time

import numpy as np

from kp_promp.demonstration import example_paths, load_demonstrations
from kp_promp.model import learn
from kp_promp.runtime import single_threaded_blas

PAPER_SECONDS = 4.6
REPEATS = 20


def main() -> None:
    _blas = single_threaded_blas()  # noqa: F841
    demos = load_demonstrations(example_paths())
    for components in (1, 2):
        learn(demos, 0.15, 2.0, components=components)  # warm-up: imports, caches
        times = []
        for _ in range(REPEATS):
            start = time.perf_counter()
            learn(demos, 0.15, 2.0, components=components)
            times.append(time.perf_counter() - start)
        median = float(np.median(times))
        print(f"learning phase, {len(demos)} demonstrations, {components} component(s): median "
              f"{median * 1e3:.1f} ms, max {max(times) * 1e3:.1f} ms over {REPEATS} runs; paper "
              f"{PAPER_SECONDS:.1f} s -> {PAPER_SECONDS / median:.0f}x faster")


if __name__ == "__main__":
    main()
