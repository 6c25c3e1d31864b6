"""One Markdown report of a benchmark run: our averages beside the paper's, the methods'
ordering per motion (ours and the paper's), every table and every figure in the output folder.

The paper's numbers are its averages over scenes (Cov % / Comp cm / AUC, its Table 2's
averages). Our scenes and objects are the project's own, procedural, not the paper's
Gibson / Matterport3D scans, and the presets other than ``paper`` are shorter and smaller:
the orderings and gaps are what compare, not the absolute numbers.
"""

from __future__ import annotations

import pathlib

from bench.presets import METHODS, Preset
from bench.tables import MOTION_ORDER, to_markdown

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


def ordering(values: dict[str, float]) -> str:
    """Methods from best to worst by ``values`` (method -> number), e.g. "Paparazzo > TO > RW"."""
    ranked = sorted(values, key=lambda m: (-values[m], list(METHODS).index(m)))
    return " > ".join(METHODS[m] for m in ranked)


def write_report(tables, p: Preset, out: pathlib.Path) -> pathlib.Path:
    """``OUT/report.md`` from the built ``tables`` (bench.tables.Table) and the PNGs in ``out``;
    returns its path."""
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
        orders = []
        for mo in (m for m in MOTION_ORDER if m in p.motions):
            ours = {me: t2.cells.get((mo, me, "Average")) for me in METHODS}
            for me, c in ours.items():
                mine = "–" if c is None else f"{c.coverage:.2f} / {c.completeness_cm:.2f} / {c.auc:.3f}"
                paper = " / ".join(f"{v:.2f}" for v in PAPER[mo][me])
                lines.append(f"| {mo.upper()} | {METHODS[me]} | {mine} | {paper} |")
            have = {me: c for me, c in ours.items() if c is not None}
            for what, i in (("coverage", 0), ("AUC", 2)):
                mine = ordering({me: (c.coverage if i == 0 else c.auc) for me, c in have.items()})
                theirs = ordering({me: PAPER[mo][me][i] for me in have})
                orders.append(f"| {mo.upper()} | {what} | {mine} | {theirs} | "
                              f"{'same' if mine == theirs else '**differs**'} |")
        lines += ["", "## The methods' ordering per motion", "",
                  "Best first, among the methods this store holds; ties keep the paper's table order.", "",
                  "| motion | by | ours | paper | |", "|---|---|---|---|---|", *orders, ""]
    lines += ["## Tables", ""]
    for t in tables:
        lines += [to_markdown(t), ""]
    figures = sorted(out.glob("*.png"))
    if figures:
        lines += ["## Figures", ""]
        lines += [f"![{f.stem}]({f.name})\n" for f in figures]
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path
