"""Beyond the paper: each estimator with each gate, and the registration's noise against R.

``python -m bench.estimators`` runs Paparazzo (or ``--methods``) under the four pairs of
estimator (``ekf``, the paper's; ``fixed_lag``, the smoother) and mode gate (``paper``:
NIS < tau_n = 0.5; ``calibrated``: NIS below the chi-square(6) 95 % quantile) into the same
results file as ``bench.tables`` (each pair's rows under its own config hash; the
configuration's own pair is the tables' rows), and writes two tables:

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
import math
import pathlib
import sys

import numpy as np

from bench import cli
from bench.config import METHODS, Config, build
from bench.formats import csv_grid, latex_grid, markdown_grid, write_atomic
from bench.store import EpisodeRow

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


def pair_config(p: Config, estimator: str, gate: str) -> Config:
    """``p`` with this estimator and gate rule (its rows get their own config hash)."""
    return build({"estimator": {"kind": estimator, "gate": {"rule": gate}}}, p)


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


HEAD = ["Estimator", "Gate", "Episodes"]


def write(out: pathlib.Path, stem: str, title: str, columns, body) -> list[pathlib.Path]:
    out.mkdir(parents=True, exist_ok=True)
    head = HEAD + [c[0] for c in columns]
    spec = "llr|" + "c" * len(columns)
    return [write_atomic(out / f"{stem}.{ext}", text) for ext, text in
            (("md", markdown_grid(title, head, body)), ("csv", csv_grid(head, body)),
             ("tex", latex_grid(title, head, body, spec)))]


def _main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.estimators", description=__doc__.split("\n\n")[0])
    cli.add_config_options(ap)
    cli.add_design_options(ap, methods="paparazzo")
    cli.add_run_options(ap)
    args = ap.parse_args(argv)
    base = None
    try:
        base, methods = cli.configured(args)
        if args.print_config:
            return cli.print_config(base)
        out = cli.out_folder(args, base)
        cli.check_out(out, writing=not args.no_run, allow_empty=args.allow_empty)
        stored = cli.run_configs(args, out, {f"{est} + {gate} gate": pair_config(base, est, gate)
                                             for est, gate in PAIRS}, methods)
        rows_by_pair = {(est, gate): stored[f"{est} + {gate} gate"] for est, gate in PAIRS}
    except cli.STOPS as err:
        return cli.stopped(err, cli.out_folder(args, base))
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
        print(markdown_grid(title, HEAD + [c[0] for c in columns], body))
        for f in write(out, stem, title, columns, body):
            print(f"wrote {f}", file=sys.stderr)
    return 0


main = cli.entry(_main)

if __name__ == "__main__":
    sys.exit(main())
