"""The study's report: ``report.md`` with its tables and prose, and the files of a run (paper section V).

:func:`write_report` writes, from the raw results of :func:`sim_bridge.study.runner.run_study`,
``results.json`` (the raw results with their :func:`~sim_bridge.study.statistics.summarize`), the
figures of :mod:`sim_bridge.study.figures` and ``report.md``: the results next to the paper's
(section V-C), a verdict per claim (:mod:`sim_bridge.study.claims`), the statistics, the
demonstrations, how everything was measured, the participants, every run and the limitations.
"""

from __future__ import annotations

from pathlib import Path

from kp_promp.documents import atomic_write_json
from sim_bridge.study.claims import PAPER, claims, fmt, fmt_p
from sim_bridge.study.figures import plot_effort, plot_success
from sim_bridge.study.protocol import METHODS
from sim_bridge.study.statistics import BOOTSTRAP_SAMPLES, summarize

__all__ = ["render_markdown", "write_report"]


def _header(*columns: str) -> list[str]:
    """The header row and the separator of a Markdown table."""
    return ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]


def _table(summary: dict) -> list[str]:
    """The main table: sigma, handover successes and e per model, next to the paper's figures."""
    n, sg, ho, eff, tests = (summary["participants_per_method"], summary["sigma"], summary["handover"],
                             summary["effort"], summary["tests"])
    lines = _header("demos", "median sigma KP", "median sigma FT", "paper", "MWU p", "handover KP", "handover FT",
                    "paper", "median e KP", "median e FT", "MWU p")
    paper_s, paper_h = PAPER["sigma_median"], PAPER["handover"]
    for model in summary["models"]:
        lines.append(
            f"| {model} | {fmt(sg[model]['KP']['median'])} | {fmt(sg[model]['FT']['median'])} | "
            f"{fmt(paper_s['KP'][model])} vs {fmt(paper_s['FT'][model])} | {fmt_p(tests[model]['sigma_mwu'])} | "
            f"{ho[model]['KP']}/{n} | {ho[model]['FT']}/{n} | "
            f"{_of_eight(paper_h['KP'][model])} vs {_of_eight(paper_h['FT'][model])} | "
            f"{fmt(eff[model]['KP']['median'])} | {fmt(eff[model]['FT']['median'])} | "
            f"{fmt_p(tests[model]['effort_mwu'])} |")
    return lines


def _of_eight(count: int | None) -> str:
    """A count of the paper's 8 participants per method."""
    return "-" if count is None else f"{count}/8"


def _statistics(summary: dict) -> list[str]:
    """The tables of the tests of sigma and e."""
    lines = _header("demos", "measure", "Shapiro-Wilk p KP", "Shapiro-Wilk p FT", "MWU U", "MWU p",
                    "95 % CI of median difference KP - FT (bootstrap)")
    for model in summary["models"]:
        t = summary["tests"][model]
        for name, mwu, shap, ci in (("sigma", t["sigma_mwu"], t["sigma_shapiro"], t["sigma_median_difference_ci"]),
                                    ("e (all static runs)", t["effort_mwu"], t["effort_shapiro"],
                                     t["effort_median_difference_ci"])):
            interval = "-" if ci is None else f"[{ci[0]:.3g}, {ci[1]:.3g}]"
            lines.append(f"| {model} | {name} | {fmt_p(shap['KP'])} | {fmt_p(shap['FT'])} | {fmt(mwu['U'])} | "
                         f"{fmt_p(mwu)} | {interval} |")
    lines.append("")
    lines.append("Further tests of e (two-sided Mann-Whitney U, p): per-participant medians of e (one value per "
                 "participant, so the samples are independent), e of the successful runs only (both points), and "
                 "each method against the demonstrations.")
    lines.append("")
    lines.extend(_header("demos", "per-participant medians", "successful runs only (median KP / FT)", "KP vs demos",
                         "FT vs demos"))
    for model in summary["models"]:
        t, e = summary["tests"][model], summary["effort"][model]
        lines.append(f"| {model} | {fmt_p(t['effort_participant_mwu'])} | {fmt_p(t['effort_successful_mwu'])} "
                     f"({fmt(e['KP']['successful_median'])} / {fmt(e['FT']['successful_median'])}, n = "
                     f"{e['KP']['successful_n']} / {e['FT']['successful_n']}) | "
                     f"{fmt_p(t['effort_vs_demos_mwu']['KP'])} | {fmt_p(t['effort_vs_demos_mwu']['FT'])} |")
    return lines


def _participants_table(results: dict) -> list[str]:
    """One row per participant: demo order, successful demonstrations, varied traits."""
    traits = results["settings"]["varied_traits"]
    lines = _header("participant", "demo order", "successful demos", *traits)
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
    """One row per model: the points of every test run and sigma."""
    tests = results["config"]["tests"]
    lines = _header("participant", "model (demos used)", *tests, "sigma")
    for entry in results["models"]:
        cells = {run["scenario"]: f"{run['points']}" + ("" if run["points"] == 2 else f" ({run['reason']})")
                 for run in entry["runs"]}
        note = entry.get("learning_error", "")
        lines.append(f"| {entry['participant']} | {entry['model']} ({entry['demos_used']}) | "
                     + " | ".join(cells.get(t, note or "-") for t in tests)
                     + f" | {sum(run['points'] for run in entry['runs'])} |")
    return lines


def render_markdown(results: dict, summary: dict) -> str:
    """The report (see :mod:`sim_bridge.study.protocol` for the protocol it describes)."""
    config, settings, timing, demos = results["config"], results["settings"], results["timing"], \
        summary["demonstrations"]
    n = config["participants"]
    quick = " (quick run: too few participants for the statistics to mean anything)" if config.get("quick") else ""
    lines = [
        "# Simulated user study: key positions (KP) against full trajectories (FT)" + quick, "",
        f"{n} simulated participant{'s' if n != 1 else ''} per method, 8 demonstrations each, models from the "
        f"first 4, the first 6 and all successful demonstrations, each tested on {', '.join(config['tests'])} "
        f"(sigma in 0..{2 * len(config['tests'])}). Study seed {config['seed']}. Generated by "
        "`kp-promp study` (sim_bridge/study/); raw data in `results.json`.", "",
        "## Results next to the paper", "",
        *_table(summary), "",
        "Handover: participants whose model scored both the pick and the place. e: median over all static runs "
        "(m^2/s^3). The paper gives no number where a cell shows '-'.", "",
        "![sigma](success_score.png)", "", "![e](effort.png)", "",
        "## Does it agree with the paper?", "",
        *_header("claim of the paper", "measured here", "verdict"),
        *[f"| {c} | {m} | {v} |" for c, m, v in claims(summary)], "",
        "## Statistics", "",
        "Two-sided Mann-Whitney U tests KP against FT (scipy.stats.mannwhitneyu), Shapiro-Wilk normality tests of "
        "each group (scipy.stats.shapiro; 'n/a' for fewer than 3 values or constant data), and a percentile "
        f"bootstrap ({BOOTSTRAP_SAMPLES} resamples, seeded with the study seed) of the difference of medians. "
        "The e tests over all static runs treat the runs of one participant as independent, as the paper's "
        "Fig. 6 pools them; the per-participant test below does not.", "",
        *_statistics(summary), "",
        "## Demonstrations", "",
        *_header("method", "given", "successful (used)", "median duration (s)", "median active part (s)", "median e",
                 "paper median duration (s)"),
        *[f"| {m} | {demos[m]['given']} | {demos[m]['successful']} | {fmt(demos[m]['duration_median'])} | "
          f"{fmt(demos[m]['active_duration_median'])} | {fmt(demos[m]['effort_median'])} | "
          f"{fmt(PAPER['demo_duration_median'][m])} |" for m in METHODS], "",
        "Median duration T (s) of the learned skills (KP: the time-optimal timing at the limits; FT: the mean "
        "demonstrated durations), without the gripper dwells: "
        + "; ".join(f"{model} demonstrations: KP {fmt(summary['skill_duration'][model]['KP'])}, FT "
                    f"{fmt(summary['skill_duration'][model]['FT'])}" for model in summary["models"]) + ".", "",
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
    """The commit the study ran from, and whether files differed from it."""
    if not code.get("commit"):
        return "commit unknown"
    changed = code.get("changed") or []
    return f"commit {code['commit'][:12]}" + (f", with {len(changed)} Python files changed or new since "
                                              f"(listed in results.json)" if changed else "")


def _method_text(settings: dict) -> list[str]:
    """The section on how teaching, learning, control, runs, score and e were done."""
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
    """The paragraph on the population of simulated participants."""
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
    """The section on the limitations and the deviations from the paper."""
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
