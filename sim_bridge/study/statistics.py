"""The study's statistics and the summary of every number in its report (paper section V-C).

As in the paper: two-sided Mann-Whitney U tests KP against FT, and Shapiro-Wilk tests of every
group (the paper's footnote 2: normality was rejected, hence the non-parametric tests), both from
scipy.stats; in addition a percentile bootstrap 95 % interval of the difference of medians, seeded
with the study seed.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
from scipy import stats

from sim_bridge.study.measures import (demo_efforts, efforts, handover_successes, participant_median_efforts, sigma,
                                       skill_durations)
from sim_bridge.study.protocol import METHODS, MODELS

__all__ = ["BOOTSTRAP_SAMPLES", "bootstrap_median_difference", "mann_whitney", "shapiro", "summarize"]

BOOTSTRAP_SAMPLES = 10000


def _median(values: Sequence[float]) -> float | None:
    return float(np.median(values)) if len(values) else None


def mann_whitney(a: Sequence[float], b: Sequence[float]) -> dict:
    """Two-sided Mann-Whitney U; ``p`` None when a group is empty or all values are equal."""
    if not len(a) or not len(b) or len(set(a) | set(b)) < 2:
        return {"U": None, "p": None, "n": [len(a), len(b)]}
    result = stats.mannwhitneyu(a, b, alternative="two-sided")
    return {"U": float(result.statistic), "p": float(result.pvalue), "n": [len(a), len(b)]}


def shapiro(values: Sequence[float]) -> dict:
    """Shapiro-Wilk; ``p`` None below 3 values or for constant data (the test is undefined)."""
    if len(values) < 3 or len(set(values)) < 2:
        return {"W": None, "p": None, "n": len(values)}
    result = stats.shapiro(values)
    return {"W": float(result.statistic), "p": float(result.pvalue), "n": len(values)}


def bootstrap_median_difference(a: Sequence[float], b: Sequence[float], rng: np.random.Generator,
                                samples: int = BOOTSTRAP_SAMPLES) -> list[float] | None:
    """95 % percentile interval of median(a) - median(b), resampling each group; None when a group is empty.

    Draws the same resamples as ``scipy.stats.bootstrap(..., method="percentile")`` with this generator,
    but scipy (1.18) takes its quantiles at (1 - 0.95) / 2 = 0.025000000000000022, which moves interpolated
    ends by an ulp, and refuses groups of one value; here the interval is at exactly 2.5 and 97.5 %.
    """
    if not len(a) or not len(b):
        return None
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    diff = (np.median(rng.choice(a, (samples, a.size)), axis=1) - np.median(rng.choice(b, (samples, b.size)), axis=1))
    return [float(v) for v in np.percentile(diff, [2.5, 97.5])]


def study_models(results: dict) -> tuple[str, ...]:
    """The models a study ran (results written before ``models`` was recorded ran all of them)."""
    return tuple(results["config"].get("models", MODELS))


def summarize(results: dict) -> dict:
    """Every number of the report, computed from the raw results (seeded by the study seed)."""
    rng = np.random.default_rng(results["config"]["seed"])
    models = study_models(results)
    summary = {"models": list(models), "sigma": {}, "handover": {}, "effort": {}, "tests": {}}
    for model in models:
        s = {m: sigma(results, m, model) for m in METHODS}
        e = {m: efforts(results, m, model) for m in METHODS}
        ok = {m: efforts(results, m, model, successful_only=True) for m in METHODS}
        per = {m: participant_median_efforts(results, m, model) for m in METHODS}
        summary["sigma"][model] = {m: {"values": s[m], "median": _median(s[m])} for m in METHODS}
        summary["handover"][model] = {m: handover_successes(results, m, model) for m in METHODS}
        summary["effort"][model] = {m: {"values": e[m], "median": _median(e[m]), "successful_median": _median(ok[m]),
                                        "successful_n": len(ok[m])} for m in METHODS}
        summary["tests"][model] = {
            "sigma_mwu": mann_whitney(s["KP"], s["FT"]),
            "sigma_shapiro": {m: shapiro(s[m]) for m in METHODS},
            "sigma_median_difference_ci": bootstrap_median_difference(s["KP"], s["FT"], rng),
            "effort_mwu": mann_whitney(e["KP"], e["FT"]),
            "effort_shapiro": {m: shapiro(e[m]) for m in METHODS},
            "effort_median_difference_ci": bootstrap_median_difference(e["KP"], e["FT"], rng),
            "effort_participant_mwu": mann_whitney(per["KP"], per["FT"]),
            "effort_successful_mwu": mann_whitney(ok["KP"], ok["FT"]),
            "effort_vs_demos_mwu": {m: mann_whitney(e[m], demo_efforts(results)) for m in METHODS},
        }
    summary["skill_duration"] = {model: {m: _median(skill_durations(results, m, model)) for m in METHODS}
                                 for model in models}
    summary["demonstrations"] = _demonstration_summary(results)
    summary["participants_per_method"] = results["config"]["participants"]
    summary["runs_per_model"] = len(results["config"]["tests"])
    return summary


def _demonstration_summary(results: dict) -> dict:
    """Per method the demonstrations given and kept, their median durations and e, why they failed."""
    methods = {p["name"]: p["method"] for p in results["participants"]}
    out = {}
    for method in METHODS:
        demos = [d for d in results["demonstrations"] if methods[d["participant"]] == method]
        ok = [d for d in demos if d["success"]]
        out[method] = {"given": len(demos), "successful": len(ok),
                       "duration_median": _median([d["duration"] for d in demos]),
                       "active_duration_median": _median([d["active_duration"] for d in ok]),
                       "effort_median": _median([d["effort"] for d in ok]),
                       "failures": sorted({d["reason"] for d in demos if not d["success"]})}
    out["effort_median"] = _median(demo_efforts(results))
    return out
