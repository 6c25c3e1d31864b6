"""Beyond the paper: each estimator with each gate, and the registration's noise against R.

``python -m bench.estimators`` runs Paparazzo (or ``--methods``) under the four pairs of
estimator (``ekf``, the paper's; ``fixed_lag``, the smoother) and mode gate (``paper``:
NIS < tau_n = 0.5; ``calibrated``: NIS below the chi-square(6) 95 % quantile) into the same
results file as ``bench.tables`` (the preset's own pair, ekf + paper, is the tables' rows;
the others are stored under ``PRESET+ESTIMATOR+GATE``), and writes two tables:

- Table E: coverage, AUC, the share of steps the policy spent in Mapping Mode, the gate's
  switches per episode, the RMS error of the estimated pose of O, and ms per step;
- Table N: the pose measurements against the truth and against the measurement noise R that
  every estimator assumes (1e-3 per axis: 1.8 deg and 3.2 cm): their RMS error, the mean of
  e^T R^-1 e (6 if R were the real noise), the NIS's median and the share of measurements
  with NIS below 0.5. That share says whether the paper's tau_n can hold here: four such
  steps in a row are needed to enter Mapping Mode.
"""

from __future__ import annotations

import argparse
import csv
import io
import math
import os
import pathlib
import sys

import numpy as np

from bench.presets import METHODS, PRESETS, Preset, choose, preset
from bench.runner import RunError
from bench.store import EpisodeRow, ResultsStore, StoreError
from bench.tables import parse_only, selection, stopped, write_atomic
from pz.config import ConfigError

PAIRS = (("ekf", "paper"), ("ekf", "calibrated"), ("fixed_lag", "paper"), ("fixed_lag", "calibrated"))

# (heading, how a row's metrics give it, format[, how the episodes' values combine: the mean unless given])
E_COLUMNS = (
    ("Cov %", lambda m: m["coverage"], "{:.2f}"),
    ("AUC", lambda m: m["auc"], "{:.3f}"),
    ("Mapping Mode %", lambda m: 100.0 * m["mapping_steps"] / m["steps"], "{:.1f}"),
    ("switches", lambda m: m["gate_switches"], "{:.1f}"),
    ("pose RMSE deg", lambda m: m["pose_rmse_deg"], "{:.2f}"),
    ("pose RMSE mm", lambda m: m["pose_rmse_mm"], "{:.1f}"),
    ("ms / step", lambda m: sum(m["ms_per_step"].values()), "{:.0f}"),
)
N_COLUMNS = (
    ("meas. RMSE deg", lambda m: m["meas_rmse_deg"], "{:.3f}"),
    ("meas. RMSE mm", lambda m: m["meas_rmse_mm"], "{:.2f}"),
    ("e'R^-1 e (6 if R held)", lambda m: m["meas_nees"], "{:.3f}"),
    ("the same, median episode", lambda m: m["meas_nees"], "{:.3f}", np.median),
    ("NIS median", lambda m: m["nis_median"], "{:.3f}"),
    ("NIS < 0.5 %", lambda m: 100.0 * m["nis_below_0_5"], "{:.1f}"),
    ("NIS < gate's bound %", lambda m: 100.0 * m["nis_below_bound"], "{:.1f}"),
)


def pair_preset(p: Preset, estimator: str, gate: str) -> Preset:
    """The preset as narrowed, with this estimator and gate (and the matching store name)."""
    return preset(p.name.split("+")[0], p.scenes, p.objects, p.motions, p.runs, p.steps, p.horizon, estimator, gate)


def _combine(rows: list[EpisodeRow], get, agg=np.mean) -> float:
    """The mean (or ``agg``) of the figure over the rows that have it (finite); nan when none has it."""
    vals = []
    for r in rows:
        try:
            v = float(get(r.metrics))
        except (KeyError, TypeError):
            continue
        if math.isfinite(v):
            vals.append(v)
    return float(agg(vals)) if vals else float("nan")


def table_rows(rows_by_pair: dict, columns) -> list[list[str]]:
    out = []
    for (est, gate), rows in rows_by_pair.items():
        vals = [c[2].format(v) if math.isfinite(v := _combine(rows, c[1], *c[3:])) else "–" for c in columns]
        out.append([est, gate, str(len(rows))] + vals)
    return out


def to_markdown(title: str, columns, body: list[list[str]]) -> str:
    head = ["Estimator", "Gate", "Episodes"] + [c[0] for c in columns]
    lines = [f"**{title}**", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines) + "\n"


def to_csv(columns, body: list[list[str]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["estimator", "gate", "episodes"] + [c[0] for c in columns])
    w.writerows(body)
    return buf.getvalue()


def to_latex(title: str, columns, body: list[list[str]]) -> str:
    esc = lambda s: s.replace("%", r"\%").replace("_", r"\_").replace("^", r"\^{}")  # noqa: E731
    lines = [r"\begin{table}[t]", r"  \centering", f"  \\caption{{{esc(title)}}}", r"  \resizebox{\linewidth}{!}{",
             f"  \\begin{{tabular}}{{ll r|{'c' * len(columns)}}}", r"    \toprule",
             "    " + " & ".join(esc(h) for h in ["Estimator", "Gate", "Ep."] + [c[0] for c in columns]) + r" \\",
             r"    \midrule"]
    lines += ["    " + " & ".join(esc(v) for v in r) + r" \\" for r in body]
    lines += [r"    \bottomrule", r"  \end{tabular}", "  }", r"\end{table}"]
    return "\n".join(lines) + "\n"


def write(out: pathlib.Path, stem: str, title: str, columns, body) -> list[pathlib.Path]:
    out.mkdir(parents=True, exist_ok=True)
    return [write_atomic(out / f"{stem}.{ext}", text) for ext, text in
            (("md", to_markdown(title, columns, body)), ("csv", to_csv(columns, body)),
             ("tex", to_latex(title, columns, body)))]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.estimators", description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="default", help=f"one of {', '.join(PRESETS)} (default: default)")
    ap.add_argument("--methods", default="paparazzo", help="comma-separated methods (default: paparazzo)")
    ap.add_argument("--only", metavar="KEY=NAME,...", help="narrow to these scenes, objects or motions, as in "
                                                          "bench.tables (e.g. scene=apartment,scene=office)")
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), help="local worker processes")
    ap.add_argument("--out", help="output folder (default: out/tables/PRESET, the tables' results file)")
    ap.add_argument("--no-run", action="store_true", help="only report what the store holds")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out or f"out/tables/{args.preset}")
    try:
        only = parse_only(args.only)
        methods = choose("method", only.pop("methods", args.methods), tuple(METHODS))
        if args.workers < 1:
            raise ConfigError(f"--workers must be at least 1, got {args.workers}")
        base = preset(args.preset, only.get("scenes"), only.get("objects"), only.get("motions"))
        rows_by_pair = {}
        with ResultsStore(out / "results.sqlite") as store:
            from bench.runner import check_config, run

            for est, gate in PAIRS:
                p = pair_preset(base, est, gate)
                if args.no_run:
                    check_config(store, p)
                else:
                    print(f"{est} + {gate} gate: {p.name}", file=sys.stderr)
                    run(p, methods, store, args.workers, progress=not args.quiet)
                rows_by_pair[(est, gate)] = [r for r in selection(store.rows(p.name), p) if r.key.method in methods]
    except (ConfigError, StoreError, RunError, KeyboardInterrupt) as err:
        return stopped(err, out)
    who = ", ".join(METHODS[m] for m in methods)
    where = base.describe().rsplit("; estimator", 1)[0]  # the pair is in each row
    e_title = (f"Table E. {who}: each estimator with each gate, means over episodes "
               f"(Mapping Mode %: the policy's steps in it; switches: the gate's per episode; {where}).")
    n_title = (f"Table N. {who}: the pose measurements against the truth and against R = 1e-3 I6 "
               f"(about 1.8 deg and 32 mm per axis); per episode over its measurements, then the mean over "
               f"episodes (or the median episode, where it says so) ({where}).")
    tables = [("table_estimators", e_title, E_COLUMNS), ("table_noise", n_title, N_COLUMNS)]
    for stem, title, columns in tables:
        body = table_rows(rows_by_pair, columns)
        print(to_markdown(title, columns, body))
        for f in write(out, stem, title, columns, body):
            print(f"wrote {f}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
