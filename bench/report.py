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

from bench.config import METHODS, MOTION_ORDER, Config
from bench.formats import write_atomic
from pz.registration import REFUSALS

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


# dated measurements, made apart from any one run, of why a pair of methods can rank the other way
# round than in the paper; the report cites them and prints none of their numbers
MEASURED_CAUSES = {
    frozenset({"ris", "to"}): "docs/results/2026-12-17-path-execution.md",
    frozenset({"ris", "rw"}): "docs/results/2026-12-17-path-execution.md",
}


def paired(rows, a: str, b: str, motion: str, metric: str) -> tuple[float, float, int, int]:
    """a - b over the episodes both methods ran (same scene, object, motion and run): (mean,
    standard error, episodes, episodes a won)."""
    by = {}
    for r in rows:
        if r.key.motion == motion and r.key.method in (a, b):
            by.setdefault((r.key.scene, r.key.object, r.key.run), {})[r.key.method] = r.metrics[metric]
    return differences([v[a] - v[b] for v in by.values() if len(v) == 2])


def differences(d) -> tuple[float, float, int, int]:
    """Paired differences as (mean, standard error, how many, how many above 0); NaNs when none."""
    d = np.asarray(d, np.float64)
    if not len(d):
        return float("nan"), float("nan"), 0, 0
    se = float(d.std(ddof=1) / np.sqrt(len(d))) if len(d) > 1 else float("nan")
    return float(d.mean()), se, len(d), int((d > 0).sum())


def _swapped(ours: list[str], theirs: list[str]) -> list[tuple[str, str]]:
    """Pairs (a, b) that we rank a above b and the paper b above a."""
    return [(a, b) for i, a in enumerate(ours) for b in ours[i + 1:] if theirs.index(b) < theirs.index(a)]


def why_lines(rows, mo: str, what: str, ours: dict, theirs: dict) -> list[tuple[str, frozenset]]:
    """For one motion and metric: each pair ranked the other way round than in the paper, with
    its paired difference over our episodes, and the pair."""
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


def paired_lines(rows, motions) -> list[str]:
    """Paparazzo - TO and RIS - TO per motion, coverage points and AUC, over the same episodes."""
    lines = ["| pair | " + " | ".join(m.upper() for m in motions) + " |", "|---|" + "---|" * len(motions)]
    for a, b in (("paparazzo", "to"), ("ris", "to"), ("paparazzo", "ris")):
        for metric, fmt in (("coverage", "{:+.2f}"), ("auc", "{:+.3f}")):
            cells = []
            for mo in motions:
                mean, se, n, won = paired(rows, a, b, mo, metric)
                spread = f" +- {fmt.format(se).lstrip('+')}" if se == se else ""  # no standard error of one
                cells.append("–" if not n else f"{fmt.format(mean)}{spread} ({won}/{n})")
            label = "coverage points" if metric == "coverage" else "AUC"
            lines.append(f"| {METHODS[a]} - {METHODS[b]}, {label} | " + " | ".join(cells) + " |")
    return lines


WRONG_AXIS_DEG = 10.0  # an episode whose measurements are this far off (RMS) registered a wrong pose at least once


def refusal_lines(rows, motions) -> list[str]:
    """Per method and motion: the share of attempted registrations refused, by reason, and the
    frames registered and points merged per episode (rows stored before these counts: none)."""
    lines = ["| motion | method | refused % | " + " | ".join(REFUSALS) + " | registered / ep. | lost, not tried / ep. "
             "| new points / ep. | wrong-axis episodes |", "|---|---|---|" + "---|" * (len(REFUSALS) + 4)]
    for mo in motions:
        for me in METHODS:
            rs = [r.metrics for r in rows if r.key.motion == mo and r.key.method == me
                  and "refused_fit" in r.metrics]
            if not rs:
                continue
            refused = {k: sum(m[f"refused_{k}"] for m in rs) for k in REFUSALS}
            registered = sum(m["measured"] for m in rs)
            tried = registered + sum(refused.values())
            share = 100.0 * sum(refused.values()) / tried if tried else float("nan")
            per = [f"{100.0 * refused[k] / tried:.1f}" if tried else "–" for k in REFUSALS]
            lines.append(f"| {mo.upper()} | {METHODS[me]} | {share:.1f} | " + " | ".join(per) +
                         f" | {registered / len(rs):.1f} | {sum(m['unregistered_lost'] for m in rs) / len(rs):.1f} "
                         f"| {sum(m['new_points'] for m in rs) / len(rs):.0f} "
                         f"| {sum(m.get('meas_rmse_deg', 0.0) > WRONG_AXIS_DEG for m in rs)} of {len(rs)} |")
    return lines if len(lines) > 2 else []


def write_report(markdowns: list[str], tables, p: Config, out: pathlib.Path, rows=None, configs=None,
                 others=()) -> pathlib.Path:
    """``OUT/report.md`` from the built ``tables`` (bench.tables.Table) and their ``markdowns``,
    the stored ``rows`` they came from (for the paired differences where our ordering differs
    from the paper's), the configuration files of their hashes (``configs``: method -> file
    name), the config hashes of the store's ``others`` rows, and the PNGs in ``out``; every
    figure it prints is computed from these. Returns its path."""
    t2 = next((t for t in tables if t.name == "2"), None)
    n = len(rows) if rows is not None else 0
    lines = [f"# Benchmark report: {p.name}", "",
             f"{p.describe()}; {n} stored episodes of this configuration.", "",
             "**Read with care.** Our scenes and objects are this project's own procedural ones, not the "
             "paper's Gibson / Matterport3D scans. Compare the methods' ordering and gaps with the paper's, "
             "not the absolute numbers.", ""]
    if p.oracle:
        lines += ["**Oracle registration.** Every detected frame was placed at the object's true pose, which "
                  "the benchmark handed in: a diagnostic of what registration costs each method "
                  "(`python -m bench.gap`), no method's result.", ""]
    if configs:
        lines += ["Configurations (beside `results.sqlite`): " + ", ".join(
            f"{p.label(m)} [`{f}`]({f})" for m, f in configs.items()) + ".", ""]
    if others:
        lines += [f"The store also holds episodes of {len(others)} other configuration(s) (config hashes "
                  f"{', '.join(others)}); they are in no table here.", ""]
    if t2 is not None:
        lines += ["## Our averages beside the paper's", "",
                  "Cov % / Comp cm / AUC, averaged over scenes and objects (ours) and over scenes (the paper's).",
                  "", "| motion | method | ours | episodes | paper |", "|---|---|---|---|---|"]
        orders, whys = [], []
        for mo in (m for m in MOTION_ORDER if m in p.design.motions):
            ours = {me: t2.cells.get((mo, me, "Average")) for me in METHODS}
            for me, c in ours.items():
                mine = ("–" if c is None else c.blank
                        or f"{c.coverage:.2f}{c.marker} / {c.completeness_cm:.2f} / {c.auc:.3f}")
                paper = " / ".join(f"{v:.2f}" for v in PAPER[mo][me])
                lines.append(f"| {mo.upper()} | {p.label(me)} | {mine} | {0 if c is None else c.episodes} | {paper} |")
            # a cell that measured nothing has no place in an ordering
            have = {me: c for me, c in ours.items() if c is not None and not c.blank}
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
            cited = list(dict.fromkeys(MEASURED_CAUSES[pair] for line, pair in whys
                                       if pair in MEASURED_CAUSES and "a tie" not in line))
            lines += ["### Where ours differs", "",
                      "Each pair of methods ranked the other way round than in the paper, with the paired "
                      "difference over this store's episodes (mean +- standard error).", "",
                      *(line for line, _ in whys), ""]
            if cited:
                lines += ["A measurement of why (a separate, dated run, not this one): "
                          + ", ".join(f"`{c}`" for c in cited) + " in the repository.", ""]
    motions = [m for m in MOTION_ORDER if m in p.design.motions]
    if rows:
        lines += ["## Paired differences", "",
                  "Over the episodes both methods ran (same scene, object, motion and run): mean +- standard "
                  "error (wins / episodes).", "", *paired_lines(rows, motions), ""]
        refusals = refusal_lines(rows, motions)
        if refusals:
            lines += ["## Registration: frames refused per method and motion", "",
                      "Of the frames whose registration was tried (registered + refused), the share refused, in "
                      "all and by reason (`overlap`: too little of the frame on P's expected projection; `fit`: "
                      "fitness or RMSE; `degenerate`: a direction left free; `gate`: against the estimator's "
                      "prediction, or turning the object faster than the bound; `other`: too few points, no coarse "
                      "match, ICP failed); per episode, the frames "
                      "registered, those not tried while the track was lost, and the voxels merged into P; the "
                      "episodes whose measurements are more than 10 deg off the truth (RMS), a wrong-axis "
                      "registration at least once (`docs/registration.md` in the repository).", "", *refusals, ""]
    lines += ["## Tables", ""]
    for md in markdowns:
        lines += [md, ""]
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
