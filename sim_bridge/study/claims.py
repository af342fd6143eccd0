"""The paper's results (section V-C) and a verdict on each of its claims from the study's summary.

:data:`PAPER` holds the figures the paper gives; :func:`claims` puts each claim (sigma of KP above
FT with 4 and 6 demonstrations and alike with all, sigma improving with more demonstrations, KP's
handover successes, e of KP below FT and of both below the demonstrations) next to what was
measured, with a verdict at the paper's significance level :data:`ALPHA`. :func:`fmt` and
:func:`fmt_p` write numbers and p-values as the report prints them.
"""

from __future__ import annotations

from sim_bridge.study.protocol import METHODS

__all__ = ["ALPHA", "PAPER", "claims", "fmt", "fmt_p"]

ALPHA = 0.01
#: The paper's figures (section V-C); None where it gives none.
PAPER = {
    "sigma_median": {"KP": {"4": 9.5, "6": None, "all": None}, "FT": {"4": 4.5, "6": None, "all": 9.5}},
    "handover": {"KP": {"4": 5, "6": None, "all": 6}, "FT": {"4": 0, "6": 0, "all": 2}},
    "demo_duration_median": {"KP": 28.0, "FT": 18.0},
}


def fmt(value, digits: int = 3) -> str:
    """A number with ``digits`` significant digits if it is a float; '-' for None."""
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}g}"
    return str(value)


def fmt_p(test: dict) -> str:
    """The p-value of a test's result, or 'n/a'."""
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


def claims(summary: dict) -> list[tuple[str, str, str]]:
    """(claim, what was measured, verdict) for each of the paper's claims."""
    sg, tests, eff, ho = summary["sigma"], summary["tests"], summary["effort"], summary["handover"]
    n = summary["participants_per_method"]
    rows = []
    for model in (m for m in ("4", "6") if m in summary["models"]):
        kp, ft = sg[model]["KP"]["median"], sg[model]["FT"]["median"]
        rows.append((f"sigma: KP above FT with {model} demonstrations (MWU p < .01)"
                     + (", medians 9.5 vs 4.5" if model == "4" else ""),
                     f"medians {fmt(kp)} vs {fmt(ft)}, p = {fmt_p(tests[model]['sigma_mwu'])}",
                     _verdict(kp, ft, tests[model]["sigma_mwu"]["p"], True)))
    kp, ft, p = sg["all"]["KP"]["median"], sg["all"]["FT"]["median"], tests["all"]["sigma_mwu"]["p"]
    negligible = p is None or p >= 0.05
    rows.append(("sigma: negligible difference with all demonstrations (FT median 9.5)",
                 f"medians {fmt(kp)} vs {fmt(ft)}, p = {fmt_p(tests['all']['sigma_mwu'])}",
                 "**agrees**" if negligible else "**disagrees** (significant difference)"))
    improves = all(sg["all"][m]["median"] >= sg["4"][m]["median"] for m in METHODS)
    rows.append(("sigma improves with more demonstrations, for both methods",
                 ", ".join(f"{m}: {fmt(sg['4'][m]['median'])} -> {fmt(sg['all'][m]['median'])}" for m in METHODS),
                 "**agrees**" if improves else "**disagrees**"))
    counts = ", ".join(f"{model}: KP {ho[model]['KP']}/{n}, FT {ho[model]['FT']}/{n}" for model in summary["models"])
    rows.append(("handover: KP succeeds more often (5/8 with 4 demos, 6/8 with all; FT 0, 0 and 2 of 8)", counts,
                 _handover_verdict(ho)))
    for model in summary["models"]:
        kp, ft = eff[model]["KP"]["median"], eff[model]["FT"]["median"]
        rows.append((f"e: KP below FT with {model} demonstrations (MWU p < .01)",
                     f"medians {fmt(kp)} vs {fmt(ft)} m^2/s^3, p = {fmt_p(tests[model]['effort_mwu'])} over the runs "
                     f"(per-participant medians: p = {fmt_p(tests[model]['effort_participant_mwu'])})",
                     _effort_verdict(kp, ft, tests[model])))
    demos = summary["demonstrations"]["effort_median"]
    below = demos is not None and all(eff[model][m]["median"] is not None and eff[model][m]["median"] < demos
                                      for model in summary["models"] for m in METHODS)
    rows.append(("e: both methods below the demonstrations", f"demonstrations median {fmt(demos)} m^2/s^3",
                 "**agrees**" if below else "**disagrees** for at least one group"))
    return rows
