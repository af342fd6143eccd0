"""Statistics, figures and the Markdown report of the simulated user study (``kp-promp study``).

From the raw results of :func:`sim_bridge.study.run_study`:

* per participant and model (first 4, first 6, all successful demonstrations) the
  cumulative score sigma (sum of the pick and place points over the test runs), the
  handover successes (pick and place both scored) and the acceleration effort e of every
  static run; e of every successful demonstration;
* two-sided Mann-Whitney U tests (KP against FT) and Shapiro-Wilk tests of every group
  (scipy.stats), a seeded bootstrap 95 % interval of the difference of medians;
* violin plots like the paper's Fig. 5 (sigma) and Fig. 6 (e, demonstrations leftmost);
* ``report.md`` with the table next to the paper's figures and a verdict per claim, and
  ``results.json`` with everything.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
from scipy import stats

from kp_promp.documents import atomic_write_json
from kp_promp.plotting import _pyplot, save_figure

__all__ = ["PAPER", "summarize", "write_report"]

METHODS = ("KP", "FT")
MODELS = ("4", "6", "all")
ALPHA = 0.01
BOOTSTRAP_SAMPLES = 10000
#: The paper's figures (section V-C); None where it gives none.
PAPER = {
    "sigma_median": {"KP": {"4": 9.5, "6": None, "all": None}, "FT": {"4": 4.5, "6": None, "all": 9.5}},
    "handover": {"KP": {"4": 5, "6": None, "all": 6}, "FT": {"4": 0, "6": 0, "all": 2}},
    "demo_duration_median": {"KP": 28.0, "FT": 18.0},
}


# ---------------------------------------------------------------------------------- tables
def _runs(results: dict, method: str, model: str) -> list[tuple[dict, dict]]:
    return [(entry, run) for entry in results["models"] if entry["method"] == method and entry["model"] == model
            for run in entry["runs"]]


def _participants(results: dict, method: str) -> list[str]:
    return [p["name"] for p in results["participants"] if p["method"] == method]


def sigma(results: dict, method: str, model: str) -> list[int]:
    """Cumulative score per participant (0 for a participant without a model)."""
    scores = {name: 0 for name in _participants(results, method)}
    for entry, run in _runs(results, method, model):
        scores[entry["participant"]] += run["points"]
    return list(scores.values())


def handover_successes(results: dict, method: str, model: str) -> int:
    return sum(run["points"] == 2 for _, run in _runs(results, method, model) if not run["static"])


def efforts(results: dict, method: str, model: str, successful_only: bool = False) -> list[float]:
    """e of the static runs (optionally only those that scored both points)."""
    return [run["effort"] for _, run in _runs(results, method, model)
            if run["static"] and run["effort"] is not None and (run["points"] == 2 or not successful_only)]


def participant_median_efforts(results: dict, method: str, model: str) -> list[float]:
    per = {}
    for entry, run in _runs(results, method, model):
        if run["static"] and run["effort"] is not None:
            per.setdefault(entry["participant"], []).append(run["effort"])
    return [float(np.median(v)) for v in per.values()]


def skill_durations(results: dict, method: str, model: str) -> list[float]:
    """Durations T (s) of the learned skills, one per participant with a model."""
    return [e["model_duration"] for e in results["models"]
            if e["method"] == method and e["model"] == model and "model_duration" in e]


def demo_efforts(results: dict, method: str | None = None) -> list[float]:
    methods = {p["name"]: p["method"] for p in results["participants"]}
    return [d["effort"] for d in results["demonstrations"]
            if d["success"] and (method is None or methods[d["participant"]] == method)]


# ---------------------------------------------------------------------------------- statistics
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
    """95 % percentile interval of median(a) - median(b), resampling each group."""
    if not len(a) or not len(b):
        return None
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    diff = (np.median(rng.choice(a, (samples, a.size)), axis=1) - np.median(rng.choice(b, (samples, b.size)), axis=1))
    return [float(v) for v in np.percentile(diff, [2.5, 97.5])]


def summarize(results: dict) -> dict:
    """Every number of the report, computed from the raw results (seeded by the study seed)."""
    rng = np.random.default_rng(results["config"]["seed"])
    summary = {"sigma": {}, "handover": {}, "effort": {}, "tests": {}}
    for model in MODELS:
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
                                 for model in MODELS}
    summary["demonstrations"] = _demonstration_summary(results)
    summary["participants_per_method"] = results["config"]["participants"]
    summary["runs_per_model"] = len(results["config"]["tests"])
    return summary


def _demonstration_summary(results: dict) -> dict:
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
    all_ok = demo_efforts(results)
    out["effort_median"] = _median(all_ok)
    return out


# ---------------------------------------------------------------------------------- figures
COLORS = {"KP": "tab:blue", "FT": "tab:orange", "demos": "tab:gray"}


def _violin(ax, values: Sequence[float], position: float, color: str, rng: np.random.Generator,
            log: bool = False) -> None:
    """A violin (when the values are not all equal) with the individual values on top."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return
    data = np.log10(values) if log else values
    if np.unique(data).size > 1:
        body = ax.violinplot(data, [position], widths=0.7, showmedians=True, showextrema=False)
        for patch in body["bodies"]:
            patch.set_facecolor(color)
            patch.set_alpha(0.35)
        body["cmedians"].set_color(color)
    else:
        ax.plot([position - 0.3, position + 0.3], [data[0]] * 2, color=color)
    ax.scatter(position + rng.uniform(-0.12, 0.12, data.size), data, s=10, color=color, alpha=0.8, zorder=3)


def plot_success(summary: dict, path: Path, seed: int) -> None:
    """Fig. 5: sigma per method and number of demonstrations."""
    plt, rng = _pyplot(), np.random.default_rng(seed)
    figure, ax = plt.subplots(figsize=(7, 4))
    for k, model in enumerate(MODELS):
        for j, method in enumerate(METHODS):
            _violin(ax, summary["sigma"][model][method]["values"], 3 * k + j, COLORS[method], rng)
    ax.set_xticks([3 * k + 0.5 for k in range(len(MODELS))], [f"{m} demonstrations" for m in MODELS])
    ax.set_ylabel("cumulative success score sigma")
    ax.set_ylim(-0.5, 2 * summary["runs_per_model"] + 0.5)
    ax.legend(handles=[plt.Line2D([], [], color=COLORS[m], marker="o", linestyle="", label=m) for m in METHODS])
    ax.set_title("Success score per participant (cf. paper Fig. 5)")
    save_figure(figure, path)


def plot_effort(results: dict, summary: dict, path: Path, seed: int) -> None:
    """Fig. 6: e of the demonstrations (leftmost) and of the static reproductions, log scale."""
    plt, rng = _pyplot(), np.random.default_rng(seed)
    figure, ax = plt.subplots(figsize=(8, 4))
    _violin(ax, demo_efforts(results), 0, COLORS["demos"], rng, log=True)
    labels, ticks = ["demonstrations"], [0.0]
    for k, model in enumerate(MODELS):
        for j, method in enumerate(METHODS):
            _violin(ax, summary["effort"][model][method]["values"], 2 + 3 * k + j, COLORS[method], rng, log=True)
        labels.append(f"{model} demonstrations")
        ticks.append(2.5 + 3 * k)
    ax.set_xticks(ticks, labels)
    ax.set_ylabel("acceleration effort e [log10 m^2/s^3]")
    ax.legend(handles=[plt.Line2D([], [], color=COLORS[m], marker="o", linestyle="", label=m)
                       for m in (*METHODS, "demos")])
    ax.set_title("Acceleration effort of the static reproductions (cf. paper Fig. 6)")
    save_figure(figure, path)


# ---------------------------------------------------------------------------------- report
def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def _p(test: dict) -> str:
    return "n/a" if test["p"] is None else f"{test['p']:.2g}"


def _verdict(kp: float | None, ft: float | None, p: float | None, kp_higher: bool) -> str:
    if kp is None or ft is None:
        return "not measured"
    if (kp > ft) != kp_higher or kp == ft:
        return "**disagrees**"
    if p is not None and p < ALPHA:
        return "**agrees**"
    return "**same direction, not significant** (p >= .01)"


def _effort_verdict(kp: float | None, ft: float | None, tests: dict) -> str:
    """The paper's test pools the runs; say so when one value per participant is not significant."""
    verdict = _verdict(kp, ft, tests["effort_mwu"]["p"], False)
    per_participant = tests["effort_participant_mwu"]["p"]
    if verdict == "**agrees**" and (per_participant is None or per_participant >= ALPHA):
        return verdict + " over the runs, as the paper pools them; not significant over one median per participant"
    return verdict


def _handover_verdict(handover: dict) -> str:
    """Per model whether KP succeeded more often than FT (the paper: with every number of demonstrations)."""
    relation = {model: ("more" if h["KP"] > h["FT"] else "equal" if h["KP"] == h["FT"] else "less")
                for model, h in handover.items()}
    if all(r == "more" for r in relation.values()):
        return "**agrees** (KP more often with every number of demonstrations)"
    parts = [f"KP {r} often with {model}" if r != "equal" else f"equal with {model}" for model, r in relation.items()]
    return ("**partly agrees**: " if "more" in relation.values() else "**disagrees**: ") + ", ".join(parts)


def _claims(summary: dict) -> list[tuple[str, str, str]]:
    """(claim, what was measured, verdict) for each of the paper's claims."""
    sg, tests, eff, ho = summary["sigma"], summary["tests"], summary["effort"], summary["handover"]
    n = summary["participants_per_method"]
    rows = []
    for model in ("4", "6"):
        kp, ft = sg[model]["KP"]["median"], sg[model]["FT"]["median"]
        rows.append((f"sigma: KP above FT with {model} demonstrations (MWU p < .01)"
                     + (", medians 9.5 vs 4.5" if model == "4" else ""),
                     f"medians {_fmt(kp)} vs {_fmt(ft)}, p = {_p(tests[model]['sigma_mwu'])}",
                     _verdict(kp, ft, tests[model]["sigma_mwu"]["p"], True)))
    kp, ft, p = sg["all"]["KP"]["median"], sg["all"]["FT"]["median"], tests["all"]["sigma_mwu"]["p"]
    negligible = p is None or p >= 0.05
    rows.append(("sigma: negligible difference with all demonstrations (FT median 9.5)",
                 f"medians {_fmt(kp)} vs {_fmt(ft)}, p = {_p(tests['all']['sigma_mwu'])}",
                 "**agrees**" if negligible else "**disagrees** (significant difference)"))
    improves = all(sg["all"][m]["median"] >= sg["4"][m]["median"] for m in METHODS)
    rows.append(("sigma improves with more demonstrations, for both methods",
                 ", ".join(f"{m}: {_fmt(sg['4'][m]['median'])} -> {_fmt(sg['all'][m]['median'])}" for m in METHODS),
                 "**agrees**" if improves else "**disagrees**"))
    counts = ", ".join(f"{model}: KP {ho[model]['KP']}/{n}, FT {ho[model]['FT']}/{n}" for model in MODELS)
    rows.append(("handover: KP succeeds more often (5/8 with 4 demos, 6/8 with all; FT 0, 0 and 2 of 8)", counts,
                 _handover_verdict(ho)))
    for model in MODELS:
        kp, ft = eff[model]["KP"]["median"], eff[model]["FT"]["median"]
        rows.append((f"e: KP below FT with {model} demonstrations (MWU p < .01)",
                     f"medians {_fmt(kp)} vs {_fmt(ft)} m^2/s^3, p = {_p(tests[model]['effort_mwu'])} over the runs "
                     f"(per-participant medians: p = {_p(tests[model]['effort_participant_mwu'])})",
                     _effort_verdict(kp, ft, tests[model])))
    demos = summary["demonstrations"]["effort_median"]
    below = demos is not None and all(eff[model][m]["median"] is not None and eff[model][m]["median"] < demos
                                      for model in MODELS for m in METHODS)
    rows.append(("e: both methods below the demonstrations", f"demonstrations median {_fmt(demos)} m^2/s^3",
                 "**agrees**" if below else "**disagrees** for at least one group"))
    return rows


def _table(summary: dict) -> list[str]:
    n, sg, ho, eff, tests = (summary["participants_per_method"], summary["sigma"], summary["handover"],
                             summary["effort"], summary["tests"])
    lines = ["| demos | median sigma KP | median sigma FT | paper | MWU p | handover KP | handover FT | paper | "
             "median e KP | median e FT | MWU p |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for model in MODELS:
        paper_s = PAPER["sigma_median"]
        paper_h = PAPER["handover"]
        lines.append(
            f"| {model} | {_fmt(sg[model]['KP']['median'])} | {_fmt(sg[model]['FT']['median'])} | "
            f"{_fmt(paper_s['KP'][model])} vs {_fmt(paper_s['FT'][model])} | {_p(tests[model]['sigma_mwu'])} | "
            f"{ho[model]['KP']}/{n} | {ho[model]['FT']}/{n} | "
            f"{_of_eight(paper_h['KP'][model])} vs {_of_eight(paper_h['FT'][model])} | "
            f"{_fmt(eff[model]['KP']['median'])} | {_fmt(eff[model]['FT']['median'])} | "
            f"{_p(tests[model]['effort_mwu'])} |")
    return lines


def _of_eight(count: int | None) -> str:
    return "-" if count is None else f"{count}/8"


def _statistics(summary: dict) -> list[str]:
    lines = ["| demos | measure | Shapiro-Wilk p KP | Shapiro-Wilk p FT | MWU U | MWU p | 95 % CI of median "
             "difference KP - FT (bootstrap) |", "|---|---|---|---|---|---|---|"]
    for model in MODELS:
        t = summary["tests"][model]
        for name, mwu, shap, ci in (("sigma", t["sigma_mwu"], t["sigma_shapiro"], t["sigma_median_difference_ci"]),
                                    ("e (all static runs)", t["effort_mwu"], t["effort_shapiro"],
                                     t["effort_median_difference_ci"])):
            interval = "-" if ci is None else f"[{ci[0]:.3g}, {ci[1]:.3g}]"
            lines.append(f"| {model} | {name} | {_p(shap['KP'])} | {_p(shap['FT'])} | {_fmt(mwu['U'])} | "
                         f"{_p(mwu)} | {interval} |")
    lines.append("")
    lines.append("Further tests of e (two-sided Mann-Whitney U, p): per-participant medians of e (one value per "
                 "participant, so the samples are independent), e of the successful runs only (both points), and "
                 "each method against the demonstrations.")
    lines.append("")
    lines.append("| demos | per-participant medians | successful runs only (median KP / FT) | KP vs demos | "
                 "FT vs demos |")
    lines.append("|---|---|---|---|---|")
    for model in MODELS:
        t, e = summary["tests"][model], summary["effort"][model]
        lines.append(f"| {model} | {_p(t['effort_participant_mwu'])} | {_p(t['effort_successful_mwu'])} "
                     f"({_fmt(e['KP']['successful_median'])} / {_fmt(e['FT']['successful_median'])}, n = "
                     f"{e['KP']['successful_n']} / {e['FT']['successful_n']}) | "
                     f"{_p(t['effort_vs_demos_mwu']['KP'])} | {_p(t['effort_vs_demos_mwu']['FT'])} |")
    return lines


def _participants_table(results: dict) -> list[str]:
    traits = results["settings"]["varied_traits"]
    lines = ["| participant | demo order | successful demos | " + " | ".join(traits) + " |",
             "|---|---|---|" + "---|" * len(traits)]
    successes = {}
    for d in results["demonstrations"]:
        successes[d["participant"]] = successes.get(d["participant"], 0) + int(d["success"])
    for p in results["participants"]:
        values = []
        for name in traits:
            value = p["style"][name]
            values.append("-".join(f"{v:.3g}" for v in value) if isinstance(value, (list, tuple)) else f"{value:.3g}")
        order = " ".join(s.replace("demo", "") for s in p["order"])
        lines.append(f"| {p['name']} | {order} | {successes.get(p['name'], 0)}/{len(p['order'])} | "
                     + " | ".join(values) + " |")
    return lines


def _runs_table(results: dict) -> list[str]:
    tests = results["config"]["tests"]
    lines = ["| participant | model (demos used) | " + " | ".join(tests) + " | sigma |",
             "|---|---|" + "---|" * len(tests) + "---|"]
    for entry in results["models"]:
        cells = {run["scenario"]: f"{run['points']}" + ("" if run["points"] == 2 else f" ({run['reason']})")
                 for run in entry["runs"]}
        note = entry.get("learning_error", "")
        lines.append(f"| {entry['participant']} | {entry['model']} ({entry['demos_used']}) | "
                     + " | ".join(cells.get(t, note or "-") for t in tests)
                     + f" | {sum(run['points'] for run in entry['runs'])} |")
    return lines


def render_markdown(results: dict, summary: dict) -> str:
    """The report (see :mod:`sim_bridge.study` for the protocol it describes)."""
    config, settings, timing, demos = results["config"], results["settings"], results["timing"], \
        summary["demonstrations"]
    n = config["participants"]
    quick = " (quick run: too few participants for the statistics to mean anything)" if config.get("quick") else ""
    lines = [
        "# Simulated user study: key positions (KP) against full trajectories (FT)" + quick, "",
        f"{n} simulated participants per method, 8 demonstrations each, models from the first 4, the first 6 and "
        f"all successful demonstrations, each tested on {', '.join(config['tests'])} "
        f"(sigma in 0..{2 * len(config['tests'])}). Study seed {config['seed']}. Generated by "
        "`kp-promp study` (sim_bridge/study.py, sim_bridge/study_report.py); raw data in `results.json`.", "",
        "## Results next to the paper", "",
        *_table(summary), "",
        "Handover: participants whose model scored both the pick and the place. e: median over all static runs "
        "(m^2/s^3). The paper gives no number where a cell shows '-'.", "",
        "![sigma](success_score.png)", "", "![e](effort.png)", "",
        "## Does it agree with the paper?", "",
        "| claim of the paper | measured here | verdict |", "|---|---|---|",
        *[f"| {c} | {m} | {v} |" for c, m, v in _claims(summary)], "",
        "## Statistics", "",
        "Two-sided Mann-Whitney U tests KP against FT (scipy.stats.mannwhitneyu), Shapiro-Wilk normality tests of "
        "each group (scipy.stats.shapiro; 'n/a' for fewer than 3 values or constant data), and a percentile "
        f"bootstrap ({BOOTSTRAP_SAMPLES} resamples, seeded with the study seed) of the difference of medians. "
        "The e tests over all static runs treat the runs of one participant as independent, as the paper's "
        "Fig. 6 pools them; the per-participant test below does not.", "",
        *_statistics(summary), "",
        "## Demonstrations", "",
        "| method | given | successful (used) | median duration (s) | median active part (s) | median e | "
        "paper median duration (s) |", "|---|---|---|---|---|---|---|",
        *[f"| {m} | {demos[m]['given']} | {demos[m]['successful']} | {_fmt(demos[m]['duration_median'])} | "
          f"{_fmt(demos[m]['active_duration_median'])} | {_fmt(demos[m]['effort_median'])} | "
          f"{_fmt(PAPER['demo_duration_median'][m])} |" for m in METHODS], "",
        "Median duration T (s) of the learned skills (KP: the time-optimal timing at the limits; FT: the mean "
        "demonstrated durations), without the gripper dwells: "
        + "; ".join(f"{model} demonstrations: KP {_fmt(summary['skill_duration'][model]['KP'])}, FT "
                    f"{_fmt(summary['skill_duration'][model]['FT'])}" for model in MODELS) + ".", "",
        "Failure reasons of excluded demonstrations: "
        + ("; ".join(f"{m}: {', '.join(demos[m]['failures']) or 'none'}" for m in METHODS)) + ".", "",
        *_method_text(settings), "",
        "## Participants", "",
        *_population_text(settings), "",
        *_participants_table(results), "",
        "## Every run", "",
        "Points per run (reason of a lost point in brackets).", "",
        *_runs_table(results), "",
        *_limitations_text(), "",
        "## Run time", "",
        f"Teaching {timing['teaching_s'] / 60:.1f} min, total {timing['total_s'] / 60:.1f} min with "
        f"{timing['workers']} worker processes on {timing['machine']}. Code: "
        + _code_text(results.get("code", {})) + ".", "",
    ]
    return "\n".join(lines)


def _code_text(code: dict) -> str:
    if not code.get("commit"):
        return "commit unknown"
    changed = code.get("changed") or []
    return f"commit {code['commit'][:12]}" + (f", with {len(changed)} Python files changed or new since "
                                              f"(listed in results.json)" if changed else "")


def _method_text(settings: dict) -> list[str]:
    camera = settings["handover_camera"]
    return [
        "## How it was measured", "",
        "* Teaching: kinesthetic, through the MuJoCo physics (`sim_bridge.teacher.teach_in_scene`): the simulated "
        "hand pushes the gravity-compensated arm. A demonstration counts as failed (and is excluded, as in the "
        "paper) when its own pick or place failed, scored like the reproductions.",
        f"* Learning: KP with `kp_promp.model.learn` (v_max {settings['v_max']} m/s, a_max {settings['a_max']} "
        "m/s^2, the paper's limits), FT with `kp_promp.promp_baseline.learn_ft` (24 normalised RBFs, 12 per "
        "action, movement_primitives' regression, idle parts cut at 2 cm/s); both in the frames base and drill, "
        "two mixture components (the two boxes; one with a single demonstration) and the same covariance prior "
        + ", ".join(f"{k} {v:.3g}" for k, v in settings["regularization"].items()) + ".",
        "* Control: the same `kp_promp.skill.SkillController` and the same gains for both methods (the package's "
        "defaults, with the drill's 1 kg as payload after a grasp): "
        + ", ".join(f"{k} {v}" for k, v in settings["gains"].items()) + ", on the package's "
        "Pinocchio model of the Panda (with the rotor inertia the sim has).",
        "* Runs: in-process on `sim_bridge.sim.PandaScene`, lockstep at 1 kHz (one physics step per control "
        "cycle), the same physics and camera model the `sim_bridge` node wraps, without DDS in between. Static "
        "test poses: the true drill pose is given once at the start (the paper's prerecorded poses). Handover: "
        "the controller starts from the drill's initial pose; afterwards only the wrist camera's estimates update "
        f"it (rate {camera['rate']} Hz, noise {camera['position_noise']} m / {camera['orientation_noise']} rad, "
        f"latency {camera['latency']} s, drop-outs {camera['dropout']}, field-of-view check on, "
        f"{camera['hfov_deg']} x {camera['vfov_deg']} degrees).",
        "* Score: `kp_promp.evaluation.score_pick_and_place` on the drill's state sampled at 50 Hz, with 1 s "
        "allowed after the grasp and after the release (the sim's fingers take about 0.5 s to let go of the "
        f"squeezed drill); every run continues {settings['landing_time']} s after the skill is done so that "
        "the drill can land.",
        f"* e (eq. 11, the acceleration squared): the TCP position of the sim sampled every "
        f"{settings['path_period']} s, second differences, trapezoidal rule "
        "(`kp_promp.evaluation.acceleration_effort`), from the start of the skill to its end for a "
        "reproduction, and over the active part (idle start and end cut as for FT) of every successful "
        "demonstration of both groups. The controller carries the 1 kg payload only while the fingers hold "
        "something (an empty grasp closes them fully).",
    ]


def _population_text(settings: dict) -> list[str]:
    spread = settings["trait_spread"]
    return [
        "All participants come from one population of novices; the two groups differ only in the interface. "
        f"Each person trait of `TeachingStyle` ({', '.join(settings['varied_traits'])}) is the simulated "
        f"teacher's default times a factor drawn log-uniformly in [1/{spread}, {spread}], independently per trait "
        "and person (ranges are scaled as a whole). The defaults were written for the teacher (issue 5) before "
        "this study; the spread is one round number for every trait; the model and the seeds were fixed before "
        "the first study run and not changed after looking at any result. KP participants stop at each of the "
        "5 key positions (start, pre-grasp, grasp, above the box, release) to say 'insert here'; FT participants "
        "only say start and finish, so they stop only where the gripper acts and pass the pre-grasp and the pose "
        "above the box as via points. Both groups' strokes have the same uneven speed, hesitations and "
        "corrections, and every participant does the 8 demonstration poses in an order of their own.",
    ]


def _limitations_text() -> list[str]:
    return [
        "## Limitations and deviations from the paper", "",
        "* The participants are scripted: a person's learning during the session, fatigue, mental load and "
        "interface preferences are not modelled, and both groups follow the same task plan. The simulated "
        "teacher is slower than the paper's participants (compare the demonstration durations above).",
        "* Before the study, the pipeline was debugged on the first participant of each group; the population "
        "model and its seeds were not changed by that.",
        "* The sim's joint friction stays on (the controller feeds part of it forward), although the real "
        "Panda's torque interface compensates friction.",
        "* Handover: in-process instead of over DDS (the same physics and camera model); the controller gets the "
        "drill's initial pose at the start, because from the ready pose the drill is outside the wrist camera's "
        "view until the pusher brings it closer.",
        "* FT: the paper does not say how its 24 RBFs were split or timed; here the pick and the place are each "
        "phase-normalised between the events (start, grasp, release) and executed at the mean demonstrated "
        "durations, and the orientation is controlled from the 3 event orientations (KP: 5 key orientations).",
        "* e: a run that loses the drill is scored with the effort it took; medians over the successful runs "
        "only are given too.",
    ]


def write_report(results: dict, out: Path) -> list[Path]:
    """Write ``report.md``, ``success_score.png``, ``effort.png`` and ``results.json`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize(results)
    seed = results["config"]["seed"]
    paths = [out / "report.md", out / "success_score.png", out / "effort.png", out / "results.json"]
    raw = {k: v for k, v in results.items() if k != "summary"}
    atomic_write_json(paths[3], {**raw, "summary": summary})  # first: the raw data survive a failing figure
    plot_success(summary, paths[1], seed)
    plot_effort(results, summary, paths[2], seed)
    paths[0].write_text(render_markdown(results, summary) + "\n", encoding="utf-8")
    return paths
