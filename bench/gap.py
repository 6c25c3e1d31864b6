"""What registration costs each method: a configuration beside its oracle twin.

``python -m bench.gap`` runs the configuration's methods twice into one store, once with the
configuration's own registration and once with the oracle (``mapper.registration.kind =
"oracle"``: every detected frame placed at its true pose, a diagnostic), and writes
``gap.md`` / ``gap.csv``: per motion and method the coverage of both, their paired
difference (real - oracle, the same episode under both) with its standard error and the
episodes the oracle won, and the pairs of methods (Paparazzo - TO, RIS - TO, Paparazzo - RIS)
under each registration. Every figure is computed from the stored rows of this run's two
configurations.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys

from bench import cli
from bench.config import METHODS, MOTION_ORDER, Config, build
from bench.formats import csv_grid, markdown_grid, write_atomic
from bench.report import WRONG_AXIS_DEG, differences, paired
from pz.config import ConfigError

PAIRS = (("paparazzo", "to"), ("ris", "to"), ("paparazzo", "ris"))


def oracle_twin(p: Config) -> Config:
    """``p`` with the oracle registration (its rows get their own config hash)."""
    return build({"mapper": {"registration": {"kind": "oracle"}}}, p)


def _episode(r) -> tuple:
    """Which episode of the protocol a row is, whatever its configuration."""
    return r.key.scene, r.key.object, r.key.run


def _fmt(mean: float, se: float) -> str:
    if math.isnan(mean):
        return "–"
    return f"{mean:+.2f}" + ("" if math.isnan(se) else f" ± {se:.2f}")


def gap_rows(real, oracle, motions, methods) -> list[list[str]]:
    """Per motion and method: real and oracle coverage (means), real - oracle (paired), episodes,
    episodes the oracle won, and the real episodes with a wrong-axis registration (measurements
    more than ``WRONG_AXIS_DEG`` off the truth, RMS)."""
    out = []
    for mo in motions:
        for me in methods:
            mine = [r for r in real if r.key.method == me and r.key.motion == mo]
            a = {_episode(r): r.metrics["coverage"] for r in mine}
            b = {_episode(r): r.metrics["coverage"] for r in oracle if r.key.method == me and r.key.motion == mo}
            both = sorted(set(a) & set(b))
            d = [a[k] - b[k] for k in both]
            mean, se, n, _ = differences(d)
            if not n:
                continue
            out.append([mo.upper(), METHODS[me], f"{sum(a[k] for k in both) / n:.2f}",
                        f"{sum(b[k] for k in both) / n:.2f}", _fmt(mean, se), str(n), str(sum(x < 0 for x in d)),
                        str(sum(r.metrics.get("meas_rmse_deg", 0.0) > WRONG_AXIS_DEG for r in mine))])
    return out


def pair_rows(real, oracle, motions, methods) -> list[list[str]]:
    """Per motion and pair of methods: the paired coverage difference under each registration."""
    out = []
    for a, b in PAIRS:
        if a not in methods or b not in methods:
            continue
        for mo in motions:
            ours, orc = paired(real, a, b, mo, "coverage"), paired(oracle, a, b, mo, "coverage")
            if not ours[2] and not orc[2]:
                continue
            out.append([mo.upper(), f"{METHODS[a]} - {METHODS[b]}", _fmt(*ours[:2]), f"{ours[3]} of {ours[2]}",
                        _fmt(*orc[:2]), f"{orc[3]} of {orc[2]}"])
    return out


GAP_HEAD = ["Motion", "Method", "Cov % (ours)", "Cov % (oracle)", "ours - oracle", "episodes", "oracle higher",
            "wrong-axis (ours)"]
PAIR_HEAD = ["Motion", "Pair", "ours", "won", "oracle", "won"]


def _out(args: argparse.Namespace, base: Config | None) -> pathlib.Path:
    """``--out``, else out/gap/NAME."""
    return pathlib.Path(args.out or f"out/gap/{base.name if base is not None else args.preset}")


def _main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.gap", description=__doc__.split("\n\n")[0])
    cli.add_config_options(ap)
    cli.add_design_options(ap)
    cli.add_run_options(ap)
    args = ap.parse_args(argv)
    base = None
    try:
        base, methods = cli.configured(args)
        if base.oracle:
            raise ConfigError("bench.gap compares a registration with the oracle: give a configuration whose "
                                  "mapper.registration.kind is not 'oracle'")
        if args.print_config:
            return cli.print_config(base)
        out = _out(args, base)
        cli.check_out(out, writing=not args.no_run, allow_empty=args.allow_empty)
        stored = cli.run_configs(args, out, {"registration: " + base.mapper.registration.kind: base,
                                             "oracle": oracle_twin(base)}, methods)
        real, oracle = stored.values()
    except cli.STOPS as err:
        return cli.stopped(err, _out(args, base))
    motions = [m for m in MOTION_ORDER if m in base.design.motions]
    where = base.describe()
    g_title = (f"Table G. Coverage with {base.mapper.registration.kind} registration and with the oracle's (every "
               f"detected frame at its true pose), paired by episode; wrong-axis: episodes whose measurements are "
               f"more than {WRONG_AXIS_DEG:g} deg off the truth, RMS ({where}).")
    p_title = ("Table GP. Paired coverage differences between methods, with each registration (won: episodes "
               "the first method covered more).")
    g_body, p_body = gap_rows(real, oracle, motions, methods), pair_rows(real, oracle, motions, methods)
    text = markdown_grid(g_title, GAP_HEAD, g_body) + "\n" + markdown_grid(p_title, PAIR_HEAD, p_body)
    print(text)
    for f in (write_atomic(out / "gap.md", text), write_atomic(out / "gap.csv", csv_grid(GAP_HEAD, g_body)),
              write_atomic(out / "gap_pairs.csv", csv_grid(PAIR_HEAD, p_body))):
        print(f"wrote {f}", file=sys.stderr)
    return 0


main = cli.entry(_main)

if __name__ == "__main__":
    sys.exit(main())
