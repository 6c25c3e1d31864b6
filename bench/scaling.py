"""How the benchmark scales: episodes per hour by runner, memory per worker, and the paper
preset's projected wall time.

``python -m bench.scaling`` runs one set of episodes (by default the ``wide`` preset's studio
scene with two objects, episodes as the default preset's: 32 of the four methods) once per
runner, each into a store of its own under ``OUT/RUNNER/``, and reports

- episodes per hour, start-up included: the local pool with 1 and 2 workers, and Ray over
  1 and 2 local worker processes (``--runners``);
- the peak resident memory of one worker process (sampled every 0.2 s);
- with ``--paper-steps S`` (default 40; 0 skips it): one episode per method of the paper
  preset (512 px, the Gaussian model on) cut to S steps, run in the 2-worker pool, whose
  per-step times and memory give the projected wall time of the full protocol (1,920
  episodes of 500 steps) on this machine and on a cluster of M cores (one episode per core,
  the runners' layout). The per-step cost grows with P over an episode, so a projection from
  the first S steps is a lower bound.

Writes ``OUT/scaling.md`` and ``OUT/scaling.png``.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import pathlib
import sys
import threading
import time

from bench import cli
from bench.config import METHODS, build
from bench.presets import narrow, preset_config
from bench.runner import run
from bench.store import ResultsStore
from bench.tables import set_aside
from pz.config import ConfigError

RUNNERS = {"pool1": ("local, 1 worker (in the driver)", 1, None), "pool2": ("local pool, 2 workers", 2, None),
           "ray1": ("Ray, 1 local worker", 1, "local"), "ray2": ("Ray, 2 local workers", 2, "local")}
PAPER_EPISODES = 6 * 4 * 4 * 5  # per method: scenes x objects x motions x runs


class PeakMemory:
    """The largest resident set of any one process of this process's tree, itself included (one
    worker runs its episodes in this process), sampled every ``every`` seconds in a thread, in
    bytes (Ray's own daemons are left out)."""

    _RAY_DAEMONS = ("raylet", "gcs_server", "dashboard", "log_monitor", "monitor.py", "ray_client_server",
                    "runtime_env_agent", "dashboard_agent")

    def __init__(self, every: float = 0.2):
        self.every, self.peak = every, 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()

    def _loop(self):
        import psutil

        me = psutil.Process()
        while not self._stop.is_set():
            for p in [me, *me.children(recursive=True)]:
                try:
                    cmd = " ".join(p.cmdline())
                    if any(d in cmd for d in self._RAY_DAEMONS):
                        continue
                    self.peak = max(self.peak, p.memory_info().rss)
                except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
                    continue
            self._stop.wait(self.every)


@dataclasses.dataclass(kw_only=True)
class Measured:
    label: str
    workers: int
    episodes: int
    wall_s: float
    peak_bytes: int

    @property
    def per_hour(self) -> float:
        return 3600.0 * self.episodes / self.wall_s


def measure(p, methods, out: pathlib.Path, label: str, workers: int, ray: str | None) -> tuple[Measured, list]:
    """Run the episodes into a new store in ``out`` (an earlier one is moved aside, never deleted)."""
    out.mkdir(parents=True, exist_ok=True)
    set_aside(out / "results.sqlite")
    with ResultsStore(out / "results.sqlite") as store, PeakMemory() as mem:
        t = time.perf_counter()
        n = run(p, methods, store, workers, progress=False, ray_address=ray)
        wall = time.perf_counter() - t
        rows = store.rows()
    return Measured(label=label, workers=workers, episodes=n, wall_s=wall, peak_bytes=mem.peak), rows


def projection(rows, steps: int) -> dict:
    """Per method, the seconds of one paper episode of 500 steps from the rows' mean ms per
    step over ``steps``; and the protocol's total, in core-hours."""
    per = {}
    for r in rows:
        per.setdefault(r.key.method, []).append(sum(r.metrics["ms_per_step"].values()) * 500 / 1e3)
    seconds = {m: sum(v) / len(v) for m, v in per.items()}
    return {"episode_s": seconds, "core_hours": PAPER_EPISODES * sum(seconds.values()) / 3600.0}


def figure(results: list[Measured], path: pathlib.Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 3.2), dpi=120)
    ax.barh([m.label for m in results], [m.per_hour for m in results], color="tab:blue")
    for i, m in enumerate(results):
        ax.text(m.per_hour, i, f" {m.per_hour:.0f}", va="center", fontsize=8)
    ax.set_xlabel("episodes per hour (start-up included)")
    ax.invert_yaxis()
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.scaling", description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="wide", help="whose episodes to time (default: %(default)s, the default "
                                                      "preset's episodes on every scene-object pair)")
    ap.add_argument("--only", default="scene=studio,object=jug,object=robot", metavar="KEY=NAME,...",
                    help="the episodes to time, as in bench.tables (default: %(default)s)")
    ap.add_argument("--runners", default=",".join(RUNNERS), help=f"of {', '.join(RUNNERS)} (default: all)")
    ap.add_argument("--paper-steps", type=int, default=40, help="steps of the paper-preset episodes timed for "
                                                               "the projection (0: none)")
    ap.add_argument("--cores", default="16,64,256", help="cluster sizes M to project to (default: %(default)s)")
    ap.add_argument("--out", default="out/scaling")
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    try:
        only = cli.parse_only(args.only)
        methods = tuple(only.pop("methods", ",".join(METHODS)).split(","))
        p = narrow(preset_config(args.preset), only.get("scenes"), only.get("objects"), only.get("motions"))
        runners = [r.strip() for r in args.runners.split(",") if r.strip()]
        bad = [r for r in runners if r not in RUNNERS]
        if bad or not runners:
            raise ConfigError(f"unknown runner {bad[0] if bad else ''!r}; valid: {', '.join(RUNNERS)}")
        cores = [int(c) for c in args.cores.split(",")]
        results = []
        for r in runners:
            label, workers, ray = RUNNERS[r]
            print(f"{label}: {args.preset} {args.only}", file=sys.stderr)
            m, _ = measure(p, methods, out / r, label, workers, ray)
            print(f"  {m.episodes} episodes in {m.wall_s:.1f} s: {m.per_hour:.0f} per hour, "
                  f"peak {m.peak_bytes / 2**30:.2f} GiB per worker", file=sys.stderr)
            results.append(m)
        proj = None
        if args.paper_steps:
            q = narrow(build({"episode": {"steps": args.paper_steps}}, preset_config("paper")), "apartment", "robot",
                       "bb", runs=1)
            print(f"paper preset, {args.paper_steps} steps, one episode per method", file=sys.stderr)
            pm, rows = measure(q, tuple(METHODS), out / "paper", "paper preset, 2 workers", 2, None)
            proj = projection(rows, args.paper_steps), pm
    except cli.STOPS as err:
        return cli.stopped(err, out)
    except ValueError as err:  # a --cores that is not a list of numbers
        return cli.stopped(ConfigError(f"--cores: {err}"), out)
    cpu = os.cpu_count() or 1
    lines = [f"# Scaling: {args.preset} preset, {args.only}, {cpu} cores", "",
             "| runner | episodes | wall s | episodes per hour | peak memory per worker |", "|---|---|---|---|---|"]
    lines += [f"| {m.label} | {m.episodes} | {m.wall_s:.1f} | {m.per_hour:.0f} | {m.peak_bytes / 2**30:.2f} GiB |"
              for m in results]
    if proj is not None:
        (pr, pm) = proj
        total = pr["core_hours"]
        lines += ["", f"Paper preset (512 px, Gaussian model on), one episode per method cut to {args.paper_steps} "
                      f"steps in the 2-worker pool: peak memory {pm.peak_bytes / 2**30:.2f} GiB per worker. "
                      "Per episode of 500 steps, from the mean ms per step (a lower bound: a step costs more as P "
                      "grows):", "",
                  "| method | s per episode |", "|---|---|"]
        lines += [
            f"| {METHODS[m]} | {s:.0f} |"
            for m, s in sorted(pr["episode_s"].items(), key=lambda kv: list(METHODS).index(kv[0]))
        ]
        lines += ["", f"The full protocol, {4 * PAPER_EPISODES} episodes: {total:.0f} core-hours; "
                      f"{total / min(2, cpu):.0f} h on this machine with 2 workers; "
                      + "; ".join(f"{total / c:.1f} h on {c} cores" for c in cores)
                      + " (one episode per core, start-up and the driver's writes left out)."]
    out.mkdir(parents=True, exist_ok=True)
    (out / "scaling.md").write_text("\n".join(lines) + "\n")
    if results:
        figure(results, out / "scaling.png")
    print("\n".join(lines))
    print(f"wrote {out / 'scaling.md'} and {out / 'scaling.png'}", file=sys.stderr)
    return 0


main = cli.entry(_main)

if __name__ == "__main__":
    sys.exit(main())
