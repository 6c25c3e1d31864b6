"""The paper's tables from the benchmark: ``python -m bench.tables --all``.

Runs the preset's episodes that the results store does not hold yet (``bench.runner``), then
writes, from the stored rows:
- Table 1: Coverage % / Completeness cm / AUC per motion and method, by scene (averaged over
  objects and runs);
- Table 2: the same by object (averaged over scenes and runs);
- the supplementary Stop & Go table: final coverage per method and object under SG;
each printed as Markdown and saved as CSV, Markdown and LaTeX, a figure of coverage against
step (mean and one standard deviation over episodes, one curve per method), each method's
final point cloud for one episode (``--reconstruction``, or the preset's showcase) and the
report (``bench.report``).

Every method of the paper has its rows; one with no stored episodes has empty cells, never numbers.
Our scenes and objects are the project's own, not the paper's scans, so only the methods'
ordering and gaps compare with the paper.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import math
import os
import pathlib
import sys
import time

import numpy as np

from bench import cli
from bench.config import METHODS, MOTION_ORDER, Config, config_file, config_file_matches
from bench.formats import UNMEASURED, tex, write_atomic
from bench.presets import choose, pair_names
from bench.report import write_report
from bench.store import EpisodeKey, EpisodeRow, OutputLock, ResultsStore
from pz.config import ConfigError

TABLES = ("1", "2", "sg")
_EMPTY = "–"


@dataclasses.dataclass(frozen=True, kw_only=True)
class Cell:
    """Means over the episodes of one table cell."""

    coverage: float
    completeness_cm: float
    auc: float
    episodes: int
    undetected: int = 0  # episodes that never detected the object
    unregistered: int = 0  # episodes that detected it but never registered a frame

    @property
    def blank(self) -> str:
        """"not detected" or "not registered" when none of the cell's episodes measured anything
        (there is no number to print), else ""."""
        if self.undetected == self.episodes:
            return "not detected"
        return "not registered" if self.undetected + self.unregistered == self.episodes else ""

    @property
    def marker(self) -> str:
        """The mark of a mean that holds episodes which measured nothing, "" if it holds none."""
        return UNMEASURED if self.undetected + self.unregistered else ""


def unmeasured(metrics: list[dict]) -> tuple[int, int]:
    """Of episodes' metrics: (never detected the object, detected it but never registered a frame);
    rows stored before these counts count as measured."""
    return (sum(m.get("detected", 1) == 0 for m in metrics),
            sum(m.get("detected", 1) > 0 and m.get("measured", 1) == 0 for m in metrics))


def cell(rows: list[EpisodeRow]) -> Cell | None:
    if not rows:
        return None
    m = [r.metrics for r in rows]
    undetected, unregistered = unmeasured(m)
    return Cell(
        coverage=float(np.mean([x["coverage"] for x in m])),
        completeness_cm=float(np.mean([x["completeness_cm"] for x in m])),
        auc=float(np.mean([x["auc"] for x in m])),
        episodes=len(m),
        undetected=undetected,
        unregistered=unregistered,
    )


@dataclasses.dataclass(kw_only=True)
class Table:
    """One of the paper's tables: rows (motion, method) by column groups, or methods by objects."""

    name: str
    title: str
    caption: str
    columns: list  # column names; the last is "Average"
    rows: list  # [(motion or "", method)]
    cells: dict  # (motion, method, column) -> Cell | None
    single: bool = False  # one number (coverage) per cell instead of three
    labels: dict = dataclasses.field(default_factory=lambda: dict(METHODS))  # method -> its label (Config.label)


def _rows_where(rows, **match):
    return [r for r in rows if all(getattr(r.key, k) == v for k, v in match.items())]


def motion_table(name: str, rows: list[EpisodeRow], p: Config, by: str, methods) -> Table:
    """Table 1 (``by="scene"``) or Table 2 (``by="object"``)."""
    columns = list(p.design.scenes if by == "scene" else p.design.objects) + ["Average"]
    motions = [m for m in MOTION_ORDER if m in p.design.motions]
    cells = {}
    for mo in motions:
        for me in methods:
            sel = _rows_where(rows, motion=mo, method=me)
            for c in columns:
                cells[(mo, me, c)] = cell(sel if c == "Average" else _rows_where(sel, **{by: c}))
    other = "objects" if by == "scene" else "scenes"
    title = f"Table {name}. Coverage (%) / Completeness (cm) / AUC by motion and {by}, averaged over {other} and runs."
    return Table(
        name=name,
        title=title,
        caption="",
        columns=columns,
        rows=[(mo, me) for mo in motions for me in methods],
        cells=cells,
    )


def sg_table(rows: list[EpisodeRow], p: Config, methods) -> Table | None:
    """The supplementary table: final coverage per method and object under Stop & Go."""
    if "sg" not in p.design.motions:
        return None
    columns = list(p.design.objects) + ["Average"]
    sel = _rows_where(rows, motion="sg")
    cells = {}
    for me in methods:
        mine = _rows_where(sel, method=me)
        for c in columns:
            cells[("sg", me, c)] = cell(mine if c == "Average" else _rows_where(mine, object=c))
    title = "Table S. Coverage (%) under Stop & Go by object, averaged over scenes and runs."
    return Table(
        name="sg",
        title=title,
        caption="",
        columns=columns,
        rows=[("sg", me) for me in methods],
        cells=cells,
        single=True,
    )


def caption(p: Config, rows: list[EpisodeRow]) -> str:
    versions = sorted({r.code_version for r in rows})
    parts = [p.describe() + f" (paper: 5 runs x 500 steps at 512x512 px); {len(rows)} episodes",
             "scenes and objects are this project's own, not the paper's Gibson / Matterport3D scans"]
    if len(versions) > 1:
        parts.append(f"rows from {len(versions)} code versions: {', '.join(versions)}")
    blind, empty = unmeasured([r.metrics for r in rows])
    if blind or empty:
        parts.append(f"{blind} episodes never detected the object and {empty} never registered a frame: a cell of "
                     f"only those says so instead of a number, and {UNMEASURED} marks a mean that holds their zeros")
    return "; ".join(parts) + "."
    return "; ".join(parts) + "."


# -- formats

def _fmt(c: Cell | None, single: bool) -> list[str]:
    if c is None:
        return [_EMPTY] if single else [_EMPTY] * 3
    if c.blank:
        return [c.blank] if single else [c.blank, _EMPTY, _EMPTY]
    comp = "inf" if math.isinf(c.completeness_cm) else f"{c.completeness_cm:.2f}"
    cov = f"{c.coverage:.2f}{c.marker}"
    return [cov] if single else [cov, comp, f"{c.auc:.2f}"]


def to_markdown(t: Table) -> str:
    out = [f"**{t.title}** {t.caption}", ""]
    lead = ["Method"] if t.single else ["Motion", "Method"]
    out.append("| " + " | ".join(lead + t.columns) + " |")
    out.append("|" + "---|" * (len(lead) + len(t.columns)))
    for mo, me in t.rows:
        first = [t.labels[me]] if t.single else [mo.upper(), t.labels[me]]
        vals = [" / ".join(_fmt(t.cells[(mo, me, c)], t.single)) for c in t.columns]
        out.append("| " + " | ".join(first + vals) + " |")
    return "\n".join(out) + "\n"


def to_csv(t: Table) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["motion", "method", "label", "column", "coverage_pct", "completeness_cm", "auc", "episodes",
                "not_detected", "not_registered"])
    for mo, me in t.rows:
        for c in t.columns:
            x = t.cells[(mo, me, c)]
            if x is None:
                w.writerow([mo, me, t.labels[me], c, "", "", "", 0, 0, 0])
            else:
                w.writerow([mo, me, t.labels[me], c, f"{x.coverage:.4f}", f"{x.completeness_cm:.4f}", f"{x.auc:.4f}",
                            x.episodes, x.undetected, x.unregistered])
    return buf.getvalue()


def to_latex(t: Table) -> str:
    """The paper's layout (booktabs, multirow, graphicx); the best of each column in bold."""
    per = 1 if t.single else 3
    lead = 1 if t.single else 2
    spec = "l" * lead + "|" + "|".join(["c" * per] * len(t.columns))
    lines = [r"\begin{table*}[t]", r"  \centering", f"  \\caption{{{tex(t.title + ' ' + t.caption)}}}",
             f"  \\label{{tab:{t.name}}}", r"  \resizebox{\textwidth}{!}{", f"  \\begin{{tabular}}{{{spec}}}",
             r"    \toprule"]
    head = ["\\textbf{Method}"] if t.single else ["\\multicolumn{2}{c|}{\\textbf{Motion / Method}}"]
    if t.single:
        lines.append("    " + " & ".join(head + [f"\\textbf{{{tex(c)}}}" for c in t.columns]) + r" \\")
    else:
        groups = [f"\\multicolumn{{3}}{{c{'|' if i < len(t.columns) - 1 else ''}}}{{\\textbf{{{tex(c)}}}}}"
                  for i, c in enumerate(t.columns)]
        lines.append("    " + " & ".join(head + groups) + r" \\")
        lines.append("     & " + " & ".join(["Cov & Comp & AUC"] * len(t.columns)) + r" \\")
    lines.append(r"    \midrule")
    motions = list(dict.fromkeys(mo for mo, _ in t.rows))
    for i, mo in enumerate(motions):
        mine = [me for m2, me in t.rows if m2 == mo]
        best = _best(t, mo, mine)
        for j, me in enumerate(mine):
            vals = []
            for c in t.columns:
                for k, v in enumerate(_fmt(t.cells[(mo, me, c)], t.single)):
                    vals.append(f"\\textbf{{{v}}}" if best.get((c, k)) == me else v)
            turned = f"\\multirow{{{len(mine)}}}{{*}}{{\\rotatebox{{90}}{{{mo.upper()}}}}}"
            first = [t.labels[me]] if t.single else [turned if j == 0 else "", t.labels[me]]
            lines.append("    " + " & ".join(first + vals) + r" \\")
        if i < len(motions) - 1:
            lines.append(r"    \midrule")
    lines += [r"    \bottomrule", r"  \end{tabular}", "  }", r"\end{table*}"]
    return "\n".join(lines) + "\n"


def _best(t: Table, mo: str, methods) -> dict:
    """(column, metric index) -> the method with the best value (highest coverage and AUC, lowest
    completeness) among those with cells; no bold where fewer than two methods have a value."""
    best = {}
    for c in t.columns:
        got = {me: t.cells[(mo, me, c)] for me in methods if t.cells[(mo, me, c)] is not None}
        if len(got) < 2:
            continue
        best[(c, 0)] = max(got, key=lambda me: got[me].coverage)
        if not t.single:
            best[(c, 1)] = min(got, key=lambda me: got[me].completeness_cm)
            best[(c, 2)] = max(got, key=lambda me: got[me].auc)
    return best


def coverage_figure(rows: list[EpisodeRow], p: Config, path: pathlib.Path) -> bool:
    """Coverage against step, mean and one standard deviation over the episodes, per method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0), dpi=120)
    drawn = False
    for me in METHODS:
        curves = [r.curve for r in rows if r.key.method == me and len(r.curve) == p.episode.steps]
        if not curves:
            continue
        c = np.asarray(curves, np.float64)
        mean, sd = c.mean(0), c.std(0)
        x = np.arange(len(mean))
        line, = ax.plot(x, mean, label=f"{p.label(me)} ({len(c)} episodes)")
        ax.fill_between(x, np.clip(mean - sd, 0, 100), np.clip(mean + sd, 0, 100), color=line.get_color(), alpha=0.2)
        drawn = True
    ax.set_xlabel("step")
    ax.set_ylabel("coverage (%)")
    ax.set_ylim(0, 100)
    ax.set_xlim(0, p.episode.steps - 1)
    ax.set_title(f"Coverage over steps, {p.name}" + (" (oracle registration)" if p.oracle else ""), fontsize=10)
    ax.grid(alpha=0.3)
    if drawn:
        ax.legend(loc="lower right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return drawn


def build_tables(rows: list[EpisodeRow], p: Config, which=TABLES) -> list[Table]:
    methods = list(METHODS)
    cap = caption(p, rows)
    out = []
    if "1" in which:
        out.append(motion_table("1", rows, p, "scene", methods))
    if "2" in which:
        out.append(motion_table("2", rows, p, "object", methods))
    if "sg" in which:
        t = sg_table(rows, p, methods)
        if t is not None:
            out.append(t)
    for t in out:
        t.caption = cap
        t.labels = {me: p.label(me) for me in methods}
    return out


def selection(rows: list[EpisodeRow], p: Config, methods=tuple(METHODS)) -> list[EpisodeRow]:
    """The stored rows of ``p``: its configuration (each method's config hash) and its design
    (scene-object pairs, motions, runs)."""
    pairs = set(p.scene_objects())
    hashes = {m: p.config_hash(m) for m in methods}
    return [r for r in rows if r.key.method in hashes and r.config_hash == hashes[r.key.method]
            and (r.key.scene, r.key.object) in pairs and r.key.motion in p.design.motions and r.key.run < p.design.runs]


def write_outputs(tables: list[Table], rows, p: Config, out: pathlib.Path) -> list[pathlib.Path]:
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for t in tables:
        stem = f"table{t.name}" if t.name != "sg" else "table_sg"
        for ext, text in (("md", to_markdown(t)), ("csv", to_csv(t)), ("tex", to_latex(t))):
            written.append(write_atomic(out / f"{stem}.{ext}", text))
    fig = out / "coverage_vs_step.png"
    if coverage_figure(rows, p, fig):
        written.append(fig)
    return written


def parse_reconstruction(spec: str, p: Config) -> tuple[str, str, str, int]:
    """``SCENE,OBJECT,MOTION[,RUN]`` checked against the preset (RUN defaults to 0)."""
    parts = [s.strip() for s in spec.split(",")]
    if len(parts) not in (3, 4):
        raise ConfigError(f"--reconstruction wants SCENE,OBJECT,MOTION[,RUN], got {spec!r}")
    (scene,), (obj,), (motion,) = (choose(kind, [name], valid) for kind, name, valid in
                                   (("scene", parts[0], p.design.scenes), ("object", parts[1], p.design.objects),
                                    ("motion", parts[2], p.design.motions)))
    if (scene, obj) not in p.scene_objects():
        raise ConfigError(f"--reconstruction: preset {p.name!r} does not run {obj} in {scene}; its pairs: "
                          + pair_names(p.scene_objects()))
    run = 0 if len(parts) == 3 else int(parts[3]) if parts[3].isdigit() else -1
    if not 0 <= run < p.design.runs:
        raise ConfigError(f"--reconstruction: the run must be a number in [0, {p.design.runs - 1}], got {parts[3]!r}")
    return scene, obj, motion, run


def showcase(p: Config) -> tuple[str, str, str, int] | None:
    """The episode whose reconstructions all tables draw without ``--reconstruction``: the
    preset's showcase, run 0, where the preset as narrowed runs it."""
    if not p.design.showcase:
        return None
    scene, obj, motion = p.design.showcase
    if (scene, obj) not in p.scene_objects() or motion not in p.design.motions:
        return None
    return scene, obj, motion, 0


def reconstruction_path(out: pathlib.Path, which: tuple[str, str, str, int]) -> pathlib.Path:
    scene, obj, motion, run = which
    return out / f"reconstruction_{scene}_{obj}_{motion}_{run}.png"


def recording_path(rerun: str, method: str) -> pathlib.Path:
    """Where ``--rerun FILE.rrd`` puts one method's recording: FILE_METHOD.rrd."""
    f = pathlib.Path(rerun)
    return f.with_name(f"{f.stem}_{method}{f.suffix}")


def reconstruction_figure(p: Config, methods, which: tuple[str, str, str, int], out: pathlib.Path,
                          rerun: str | None = None) -> pathlib.Path:
    """The final point cloud P of each method for one episode, beside the ground truth, in the
    true object's frame, as a PNG in ``out``. The episodes are run again here, one after the
    other: the same seed gives the same episode as the stored one. With ``rerun`` (FILE.rrd),
    each method's episode is also recorded, to ``recording_path(rerun, method)``."""
    from bench.pictures import reconstructions
    from bench.runner import Task, episode

    scene, obj, motion, run = which
    panels = []
    for m in methods:
        print(f"reconstruction: running {m} on {scene} / {obj} / {motion} / run {run}", file=sys.stderr)
        key = EpisodeKey(method=m, scene=scene, object=obj, motion=motion, run=run, config_hash=p.config_hash(m))
        observers = []
        if rerun:
            from viz.recording import RerunRecorder

            observers.append(RerunRecorder(recording_path(rerun, m), name=f"{m}_{scene}_{obj}_{motion}_{run}"))
        r, _, world = episode(p, Task(key=key, seed=p.seed + run), observers=observers)
        for o in observers:
            print(f"wrote {o.path}", file=sys.stderr)
        if not panels:
            panels.append(("ground truth", world.truth().gt_points, None))
        panels.append((f"{p.label(m)}: {r.coverage:.1f} %", r.points, r.colors))
    path = reconstruction_path(out, which)
    reconstructions(panels, path, f"final P after {p.episode.steps} steps: {scene} / {obj} / {motion} / run {run} "
                                  f"(coverage at 1 cm); {p.name}")
    return path


def set_aside(db: pathlib.Path) -> pathlib.Path | None:
    """Move a results database (with its write-ahead log, if any) to a new name beside it, so
    that a fresh run starts empty and nothing stored is lost; returns the new path (None when
    there was nothing to move)."""
    if not db.exists():
        return None
    stamp = time.strftime("%Y%m%d-%H%M%S")
    k = 0
    while True:
        dest = db.with_name(f"{db.stem}.{stamp}{f'-{k}' if k else ''}{db.suffix}")
        if not any(pathlib.Path(f"{dest}{x}").exists() for x in ("", "-wal", "-shm")):
            break
        k += 1
    for x in ("-wal", "-shm", ""):  # the log first: the database must never be found without it
        src = pathlib.Path(f"{db}{x}")
        if src.exists():
            os.replace(src, f"{dest}{x}")
    return dest


def _main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.tables", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--all", action="store_true", help="all tables (1, 2 and Stop & Go); the default")
    ap.add_argument("--table", action="append", choices=TABLES, help="only this table (repeatable)")
    cli.add_config_options(ap)
    cli.add_design_options(ap)
    cli.add_run_options(ap)
    ap.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                    help="run the episodes as Ray tasks: on a Ray instance started here with --workers CPUs, "
                         "or on the cluster at ADDRESS (needs pip install '.[ray]')")
    again = ap.add_mutually_exclusive_group()
    again.add_argument("--resume", action="store_true",
                       help="run only the episodes the store lacks (the default)")
    again.add_argument("--fresh", action="store_true",
                       help="start an empty store: the existing results.sqlite is moved aside to "
                            "results.TIME.sqlite, never deleted")
    ap.add_argument("--report", action="store_true",
                    help="write OUT/report.md (our averages beside the paper's, the orderings per motion, every "
                         "table and figure) also when --table picks some tables; --all always writes it")
    ap.add_argument("--reconstruction", metavar="SCENE,OBJECT,MOTION[,RUN]",
                    help="also draw the final point cloud of each method for this episode side by side "
                         "(runs those episodes again), as OUT/reconstruction_*.png")
    ap.add_argument("--rerun", metavar="FILE.rrd",
                    help="with --reconstruction: a Rerun recording of each method's episode, FILE_METHOD.rrd")
    ap.add_argument("--force", action="store_true", help="with --rerun: replace recordings that exist already")
    ap.add_argument("--pictures", action="store_true",
                    help="also a top-down map of every episode run now, in OUT/episodes/ (PNG)")
    args = ap.parse_args(argv)
    which = tuple(args.table) if args.table and not args.all else TABLES
    p = None
    try:
        p, methods = cli.configured(args)
        if args.print_config:
            return cli.print_config(p)
        if args.fresh and args.no_run:
            raise ConfigError("--fresh starts an empty store and --no-run runs nothing: together they would only "
                              "replace the tables with empty ones; give one of them")
        if args.rerun and not args.reconstruction:
            raise ConfigError("--rerun records the episodes --reconstruction runs again: give --reconstruction "
                              "SCENE,OBJECT,MOTION[,RUN] too (or record one episode with python -m bench.episode)")
        for m in methods if args.rerun else ():  # each method's recording, before anything runs
            cli.check_output_file(recording_path(args.rerun, m), (".rrd",), "--rerun", args.force)
        out = cli.out_folder(args, p)
        cli.check_out(out, writing=not args.no_run, allow_empty=args.allow_empty)
        # all tables also draw the showcase, unless told to run nothing
        shown = (parse_reconstruction(args.reconstruction, p) if args.reconstruction
                 else showcase(p) if which == TABLES and not args.no_run else None)
        if args.no_run:
            with ResultsStore(out / "results.sqlite", readonly=True) as store:
                stored = store.rows()
        else:
            from bench.runner import check_ray_address, run

            check_ray_address(args.ray)
            workers = cli.local_workers(args)
            cli.before_writing(out, {"": p}, methods, progress=not args.quiet)
            with OutputLock(out):
                if args.fresh:
                    moved = set_aside(out / "results.sqlite")
                    if moved is not None:
                        print(f"moved the earlier results to {moved}", file=sys.stderr)
                with ResultsStore(out / "results.sqlite") as store:
                    n = run(p, methods, store, workers, progress=not args.quiet,
                            pictures=str(out / "episodes") if args.pictures else None, ray_address=args.ray)
                    print(f"ran {n} episodes into {store.path}", file=sys.stderr)
                    if (shown is not None and not args.reconstruction and n == 0
                            and reconstruction_path(out, shown).exists()):
                        shown = None  # the showcase's figure is there and no episode ran: not drawn again
                    stored = store.rows()
    except cli.STOPS as err:
        return cli.stopped(err, cli.out_folder(args, p))
    rows = selection(stored, p)
    hashes = {p.config_hash(m) for m in METHODS}
    others = sorted({r.config_hash for r in stored if r.config_hash not in hashes})
    tables = build_tables(rows, p, which)
    for t in tables:
        print(to_markdown(t))
    if args.no_run and not cli.can_write(out):
        print(f"warning: {out} is read-only: the tables are printed above and no file was written", file=sys.stderr)
        return 0
    for f in write_outputs(tables, rows, p, out):
        print(f"wrote {f}", file=sys.stderr)
    if shown is not None:
        print(f"wrote {reconstruction_figure(p, methods, shown, out, args.rerun)}", file=sys.stderr)
    if args.report or which == TABLES:
        full = build_tables(rows, p, TABLES) if which != TABLES else tables
        files = {m: config_file(out, p.config_hash(m)) for m in METHODS}
        configs = {m: f.name for m, f in files.items() if config_file_matches(f, p.config_hash(m))}
        for m, f in files.items():  # a file that is not its hash's configuration is not linked as one
            if f.exists() and m not in configs:
                print(f"warning: {f} does not match its hash and is not linked", file=sys.stderr)
        print(f"wrote {write_report([to_markdown(t) for t in full], full, p, out, rows, configs, others)}",
              file=sys.stderr)
    return 0


main = cli.entry(_main)

if __name__ == "__main__":
    sys.exit(main())
