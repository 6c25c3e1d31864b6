"""One Markdown report of a benchmark run: our averages beside the paper's, the methods'
ordering per motion (ours and the paper's), every table and every figure in the output folder.

The paper's numbers are its averages over scenes (Cov % / Comp cm / AUC, its Table 2's
averages). Our scenes and objects are the project's own, procedural, not the paper's
Gibson / Matterport3D scans, and the presets other than ``paper`` are shorter and smaller:
the orderings and gaps are what compare, not the absolute numbers.
"""

from __future__ import annotations

import pathlib

import numpy as np

from bench.presets import METHODS, Preset
from bench.tables import MOTION_ORDER, to_markdown, write_atomic

# the paper's averages over its six scenes: motion -> method -> (coverage %, completeness cm, AUC)
PAPER = {
    "bb": {"rw": (51.50, 2.08, 0.51), "ris": (67.07, 1.12, 0.60), "to": (75.89, 0.90, 0.70),
           "paparazzo": (81.51, 0.77, 0.75)},
    "cbb": {"rw": (51.25, 2.12, 0.50), "ris": (60.56, 1.35, 0.56), "to": (68.15, 1.11, 0.64),
            "paparazzo": (70.73, 1.11, 0.67)},
    "fb": {"rw": (50.24, 2.13, 0.50), "ris": (54.62, 1.75, 0.50), "to": (62.05, 1.45, 0.58),
           "paparazzo": (67.73, 1.23, 0.62)},
    "sg": {"rw": (51.80, 2.08, 0.51), "ris": (48.58, 2.14, 0.48), "to": (60.79, 1.41, 0.59),
           "paparazzo": (68.03, 1.20, 0.65)},
}


def ranked(values: dict[str, float]) -> list[str]:
    """Methods from best to worst by ``values`` (method -> number); a tie keeps the paper's table order."""
    return sorted(values, key=lambda m: (-values[m], list(METHODS).index(m)))


def ordering(values: dict[str, float]) -> str:
    """Methods from best to worst by ``values`` (method -> number), e.g. "Paparazzo > TO > RW"."""
    return " > ".join(METHODS[m] for m in ranked(values))


# what we measured about the pairs whose order differs from the paper's (README, "Path execution")
CAUSES = {
    frozenset({"ris", "to"}): (
        "RIS and Paparazzo share Mapping Mode's path execution, which keeps the object in view on the way "
        "(`keep_in_view_deg` = 30). Measured on apartment + office (8 episodes per motion), RIS's coverage is "
        "65.3 / 76.4 / 52.0 / 66.4 % (BB / CBB / FB / SG) with the path followed blind, as the paper does, "
        "below TO's 74.9 / 87.4 / 54.4 / 71.2 %, as in the paper; kept in view it is 75.8 / 89.1 / 57.3 / "
        "75.7 %. The ordering follows the execution, not the choice of view."),
    frozenset({"ris", "rw"}): (
        "The paper's RIS falls below RW under SG (and by AUC under FB); ours does not, for the same reason: kept "
        "in view on the way, a random reachable view still maps the object."),
}


def paired(rows, a: str, b: str, motion: str, metric: str) -> tuple[float, float, int, int]:
    """a - b over the episodes both methods ran (same scene, object, motion and run): (mean,
    standard error, episodes, episodes a won)."""
    by = {}
    for r in rows:
        if r.key.motion == motion and r.key.method in (a, b):
            by.setdefault((r.key.scene, r.key.object, r.key.run), {})[r.key.method] = r.metrics[metric]
    d = np.array([v[a] - v[b] for v in by.values() if len(v) == 2], np.float64)
    if not len(d):
        return float("nan"), float("nan"), 0, 0
    se = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("nan")
    return float(d.mean()), se, len(d), int((d > 0).sum())


def _swapped(ours: list[str], theirs: list[str]) -> list[tuple[str, str]]:
    """Pairs (a, b) that we rank a above b and the paper b above a."""
    return [(a, b) for i, a in enumerate(ours) for b in ours[i + 1:] if theirs.index(b) < theirs.index(a)]


def why_lines(rows, mo: str, what: str, ours: dict, theirs: dict) -> list[tuple[str, frozenset]]:
    """For one motion and metric: each pair ranked the other way round than in the paper, with
    its paired difference over our episodes, and the pair (a key of CAUSES where we measured why)."""
    metric = "coverage" if what == "coverage" else "auc"
    out = []
    for a, b in _swapped(ranked(ours), ranked(theirs)):
        mean, se, n, won = paired(rows, a, b, mo, metric)
        unit = " points" if metric == "coverage" else ""
        tie = " (within two standard errors: a tie at this many episodes)" if abs(mean) < 2 * se else ""
        fmt = "{:+.2f}" if metric == "coverage" else "{:+.3f}"
        line = (f"- {mo.upper()}, {what}: {METHODS[a]} above {METHODS[b]}, the paper has it the other way. "
                f"{METHODS[a]} - {METHODS[b]} over the same {n} episodes: {fmt.format(mean)} +- "
                f"{fmt.format(se).lstrip('+')}{unit}, {won} of {n} won{tie}.")
        out.append((line, frozenset({a, b})))
    return out


def write_report(tables, p: Preset, out: pathlib.Path, rows=None) -> pathlib.Path:
    """``OUT/report.md`` from the built ``tables`` (bench.tables.Table), the stored ``rows``
    they came from (for the paired differences where our ordering differs from the paper's)
    and the PNGs in ``out``; returns its path."""
    t2 = next((t for t in tables if t.name == "2"), None)
    lines = [f"# Benchmark report: preset {p.name}", "",
             f"{p.describe()}.", "",
             "**Read with care.** Our scenes and objects are this project's own procedural ones, not the "
             "paper's Gibson / Matterport3D scans, and every preset but `paper` runs fewer and shorter "
             "episodes at a smaller image than the paper's 5 runs x 500 steps at 512 x 512. Compare the "
             "methods' ordering and gaps with the paper's, not the absolute numbers.", ""]
    if t2 is not None:
        lines += ["## Our averages beside the paper's", "",
                  "Cov % / Comp cm / AUC, averaged over scenes and objects (ours) and over scenes (the paper's).",
                  "", "| motion | method | ours | paper |", "|---|---|---|---|"]
        orders, whys = [], []
        for mo in (m for m in MOTION_ORDER if m in p.motions):
            ours = {me: t2.cells.get((mo, me, "Average")) for me in METHODS}
            for me, c in ours.items():
                mine = "–" if c is None else f"{c.coverage:.2f} / {c.completeness_cm:.2f} / {c.auc:.3f}"
                paper = " / ".join(f"{v:.2f}" for v in PAPER[mo][me])
                lines.append(f"| {mo.upper()} | {METHODS[me]} | {mine} | {paper} |")
            have = {me: c for me, c in ours.items() if c is not None}
            for what, i in (("coverage", 0), ("AUC", 2)):
                ours_v = {me: (c.coverage if i == 0 else c.auc) for me, c in have.items()}
                theirs_v = {me: PAPER[mo][me][i] for me in have}
                mine, theirs = ordering(ours_v), ordering(theirs_v)
                orders.append(f"| {mo.upper()} | {what} | {mine} | {theirs} | "
                              f"{'same' if mine == theirs else '**differs**'} |")
                if mine != theirs and rows is not None:
                    whys += why_lines(rows, mo, what, ours_v, theirs_v)
        lines += ["", "## The methods' ordering per motion", "",
                  "Best first, among the methods this store holds; ties keep the paper's table order.", "",
                  "| motion | by | ours | paper | |", "|---|---|---|---|---|", *orders, ""]
        if whys:
            causes = list(dict.fromkeys(pair for _, pair in whys if pair in CAUSES))
            lines += ["### Where ours differs, and why", "",
                      "Each pair of methods ranked the other way round than in the paper, with the paired "
                      "difference over our episodes (mean +- standard error) and, where we measured it, the cause.",
                      "", *(line + (f" Cause: ({causes.index(pair) + 1})." if pair in causes else
                                    "" if "a tie" in line else " Cause: not measured.") for line, pair in whys), ""]
            lines += [f"({i + 1}) {CAUSES[pair]}\n" for i, pair in enumerate(causes)]
    lines += ["## Tables", ""]
    for t in tables:
        lines += [to_markdown(t), ""]
    beyond = [out / f"{stem}.md" for stem in ("table_estimators", "table_noise") if (out / f"{stem}.md").exists()]
    if beyond:
        lines += ["## Beyond the paper: each estimator with each gate", "",
                  "Written by `python -m bench.estimators` from this store (re-run it after new episodes).", ""]
        lines += [f.read_text().strip() + "\n" for f in beyond]
    figures = sorted(out.glob("*.png"))
    if figures:
        lines += ["## Figures", ""]
        lines += [f"![{f.stem}]({f.name})\n" for f in figures]
    return write_atomic(out / "report.md", "\n".join(lines))
