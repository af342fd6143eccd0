"""The whole simulated study over worker processes, collected into its raw results (paper section V).

:func:`run_study` draws the participants, has each teach its 8 demonstrations
(:mod:`sim_bridge.study.teaching`), then learns and tests each one's three models
(:mod:`sim_bridge.study.reproduction`). Every task is seeded from the study seed alone, so the
scheduling of the worker processes changes no result. The raw results (what ``results.json``
holds, before the summary) record the configuration, the settings of the protocol, the code the
study ran from and the run time.
"""

from __future__ import annotations

import ctypes
import json
import multiprocessing
import os
import platform
import signal
import subprocess
import sys
import time
from concurrent.futures import Executor, ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path
from typing import Callable

from kp_promp.runtime import single_threaded_blas
from sim_bridge.study.participants import TRAIT_SPREAD, VARIED_TRAITS, draw_participant
from sim_bridge.study.protocol import (A_MAX, GAINS, HANDOVER_CAMERA, LANDING_TIME, METHODS, PATH_PERIOD,
                                       REGULARIZATION, V_MAX, StudyConfig)
from sim_bridge.study.reproduction import evaluate
from sim_bridge.study.teaching import teach_demonstration

__all__ = ["run_study"]

_BLAS = None
_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _init_worker() -> None:
    global _BLAS
    _BLAS = single_threaded_blas()  # kept for the life of the worker
    _end_with_the_parent()


def _end_with_the_parent() -> None:
    """Have Linux end this worker when the study process dies (e.g. killed by a timeout).

    A pool worker in the middle of a long simulation would otherwise run on as an orphan,
    holding a core for as long as its task lasts. Elsewhere nothing is done.
    """
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() == 1:  # the parent died before prctl took effect
            os._exit(1)


def _map(executor: Executor, function: Callable, tasks: list[tuple], progress: str) -> list:
    """``function(*task)`` for every task in the workers; results in the order of the tasks, progress on stderr."""
    results, started = [], time.perf_counter()
    for k, result in enumerate(executor.map(function, *zip(*tasks)), 1):
        results.append(result)
        print(f"[study] {progress} {k}/{len(tasks)} ({time.perf_counter() - started:.0f} s)", file=sys.stderr,
              flush=True)
    return results


def run_study(config: StudyConfig) -> dict:
    """Teach, learn and evaluate every participant; returns all raw results (JSON-ready)."""
    started, code = time.perf_counter(), _code_version()  # the code the workers load now, not at the end
    participants = [draw_participant(m, i, config.seed) for m in METHODS for i in range(config.participants)]
    with ProcessPoolExecutor(config.workers, mp_context=multiprocessing.get_context("spawn"),
                             initializer=_init_worker) as executor:
        teaching = _map(executor, teach_demonstration, [(p, k) for p in participants for k in range(len(p.order))],
                        "teaching")
        taught = time.perf_counter() - started
        demos = {p.name: [r.demo for r in teaching if r.participant == p.name and r.success] for p in participants}
        tasks = [(p, model, demos[p.name], config.tests, config.seed) for p in participants for model in config.models]
        models = _map(executor, evaluate, tasks, "models")
    results = {
        "config": {**asdict(config), "tests": list(config.tests), "models": list(config.models)},
        "settings": _settings(),
        "code": code,
        "participants": [{"name": p.name, "method": p.method, "seed": p.seed, "order": list(p.order),
                          "style": asdict(p.style)} for p in participants],
        "demonstrations": [r.summary() for r in teaching],
        "models": models,
        "timing": {"teaching_s": taught, "total_s": time.perf_counter() - started, "workers": config.workers,
                   "machine": f"{platform.machine()}, {multiprocessing.cpu_count()} CPUs, Python "
                              f"{platform.python_version()}"},
    }
    return json.loads(json.dumps(results))  # plain JSON types: the same data as the saved results.json


def _code_version() -> dict:
    """The git commit the study ran from and the Python files that differ from it (None outside a checkout)."""
    root = Path(__file__).resolve().parents[2]
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=root, timeout=10)
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], capture_output=True,
                                text=True, cwd=root, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "changed": None}
    if commit.returncode != 0:
        return {"commit": None, "changed": None}
    changed = sorted(line[3:] for line in status.stdout.splitlines() if line.endswith(".py"))
    return {"commit": commit.stdout.strip(), "changed": changed}


def _settings() -> dict:
    """The protocol's settings, recorded with the results."""
    return {"gains": asdict(GAINS), "handover_camera": asdict(HANDOVER_CAMERA), "v_max": V_MAX, "a_max": A_MAX,
            "regularization": asdict(REGULARIZATION), "trait_spread": TRAIT_SPREAD,
            "varied_traits": list(VARIED_TRAITS), "path_period": PATH_PERIOD, "landing_time": LANDING_TIME}
