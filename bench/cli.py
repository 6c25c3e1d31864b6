"""The command-line options the bench commands share, and how a command stops.

Every command that runs episodes takes its configuration the same way: ``--preset NAME``,
then ``--config FILE`` (TOML) over it, then each ``--set KEY.PATH=VALUE`` in turn, then the
narrowing flags (``--scenes``, ``--only``, ...); ``--print-config`` prints the result as a
file ``--config`` loads back (docs/configuration.md).
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sqlite3
import sys
from collections.abc import Callable

from bench.config import METHODS, Config, dumps
from bench.presets import PRESETS, choose, narrow, resolve
from bench.runner import RunError
from bench.store import StoreError
from pz.cli import Terminated, describe, guarded, interrupt_status
from pz.config import ConfigError

ONLY_KEYS = {"method": "methods", "scene": "scenes", "object": "objects", "motion": "motions"}


def add_config_options(ap: argparse.ArgumentParser, preset: str = "default") -> None:
    ap.add_argument("--preset", default=preset, help=f"the preset to start from, one of {', '.join(PRESETS)} "
                                                     f"(default: {preset})")
    ap.add_argument("--config", action="append", default=[], metavar="FILE",
                    help="a TOML configuration file applied over the preset (docs/configuration.md); repeatable, "
                         "each over the ones before")
    ap.add_argument("--set", action="append", default=[], metavar="KEY.PATH=VALUE",
                    help="override one setting, e.g. --set estimator.kind=fixed_lag (repeatable; after --config)")
    ap.add_argument("--print-config", action="store_true",
                    help="print the resolved configuration as a TOML file that --config loads back, and stop")


def add_design_options(ap: argparse.ArgumentParser, methods: str | None = None) -> None:
    """The narrowing flags; ``methods``: the methods run when neither --methods nor --only names one."""
    ap.set_defaults(default_methods=methods)
    ap.add_argument("--methods",
                    help=f"comma-separated, of {', '.join(METHODS)} (default: {methods or 'all'})")
    ap.add_argument("--scenes", help="comma-separated subset of the design's scenes")
    ap.add_argument("--objects", help="comma-separated subset of the design's objects")
    ap.add_argument("--motions", help="comma-separated subset of the design's motions")
    ap.add_argument("--runs", type=int, help="runs per (scene, object, motion), instead of the design's")
    ap.add_argument("--only", action="append", metavar="KEY=NAME,...",
                    help="narrow to these methods, scenes, objects or motions, e.g. method=to,scene=studio,"
                         "motion=bb (a key given twice, or a second --only, takes both); instead of --methods, "
                         "--scenes, ...")


def add_run_options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                    help="local worker processes (default: min(2, cores))")
    ap.add_argument("--out", help="output folder (default: out/tables/NAME, NAME the configuration's name); "
                                  "holds results.sqlite and the configurations it stores")
    ap.add_argument("--no-run", action="store_true", help="only report what the store holds")
    ap.add_argument("--allow-empty", action="store_true",
                    help="with --no-run: report on a folder that holds no results yet (empty tables) instead of "
                         "refusing it")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")


def parse_only(arg: str | list[str] | None) -> dict[str, str]:
    """``--only method=to,scene=studio,scene=loft`` as {"methods": "to", "scenes": "studio,loft"}
    (a key given twice takes both values; several ``--only``, a list, are one); an unknown key
    or a pair without a value is a ConfigError. The names themselves are checked where the design
    is narrowed."""
    out: dict[str, list] = {}
    text = ",".join(arg) if isinstance(arg, list) else arg or ""
    for pair in filter(None, (p.strip() for p in text.split(","))):
        key, sep, value = pair.partition("=")
        key, value = key.strip(), value.strip()
        if key not in ONLY_KEYS or not sep or not value:
            raise ConfigError(f"--only: {pair!r} is not KEY=NAME with KEY one of {', '.join(ONLY_KEYS)}")
        out.setdefault(ONLY_KEYS[key], []).append(value)
    return {k: ",".join(v) for k, v in out.items()}


def configured(args: argparse.Namespace) -> tuple[Config, tuple]:
    """The configuration and the methods the options name: preset, file, overrides, narrowing."""
    cfg = resolve(args.preset, args.config, args.set)
    given = {k: getattr(args, k, None) for k in ("methods", "scenes", "objects", "motions")}
    for kind, names in parse_only(getattr(args, "only", None)).items():
        if given[kind] is not None:
            raise ConfigError(f"--only and --{kind} both narrow the {kind}: give one of them")
        given[kind] = names
    cfg = narrow(cfg, given["scenes"], given["objects"], given["motions"], getattr(args, "runs", None))
    names = given["methods"] if given["methods"] is not None else getattr(args, "default_methods", None)
    methods = tuple(METHODS) if names is None else choose("method", names, tuple(METHODS))
    if getattr(args, "workers", 1) < 1:
        raise ConfigError(f"--workers must be at least 1, got {args.workers}")
    return cfg, methods


def out_folder(args: argparse.Namespace, cfg: Config | None) -> pathlib.Path:
    """``--out``, else out/tables/NAME (NAME-oracle for the oracle registration, so that its tables
    never take the place of a method's)."""
    if args.out:
        return pathlib.Path(args.out)
    name = cfg.name if cfg is not None else args.preset
    return pathlib.Path(f"out/tables/{name}{'-oracle' if cfg is not None and cfg.oracle else ''}")


def run_configs(args: argparse.Namespace, out: pathlib.Path, configs: dict, methods) -> dict:
    """Run each of ``configs`` (label -> Config) into the one store in ``out`` (under its lock;
    ``--no-run`` only reads it), and return each one's stored rows (label -> EpisodeRow list)."""
    import contextlib

    from bench.runner import run
    from bench.store import OutputLock, ResultsStore
    from bench.tables import selection

    workers = args.workers if args.no_run else local_workers(args)
    if not args.no_run:
        before_writing(out, configs, methods, progress=not args.quiet)
    rows = {}
    with contextlib.nullcontext() if args.no_run else OutputLock(out), \
            ResultsStore(out / "results.sqlite", readonly=args.no_run) as store:
        for label, p in configs.items():
            if not args.no_run:
                print(label, file=sys.stderr)
                run(p, methods, store, workers, progress=not args.quiet)
            rows[label] = selection(store.rows(), p, methods)
    return rows


def before_writing(out: pathlib.Path, configs: dict, methods, progress: bool = True) -> None:
    """What a run checks before its lock, its store or its files exist: every user mesh and start
    of each configuration (``bench.runner.preflight``), and that each configuration file ``out``
    holds already is its hash's (``config_file_matches``). Raises ConfigError."""
    from bench.config import check_config_file, config_file
    from bench.runner import preflight

    for p in configs.values():
        preflight(p, progress)
        for m in methods:
            check_config_file(config_file(out, p.config_hash(m)), p.config_hash(m))


def print_config(cfg: Config) -> int:
    sys.stdout.write(dumps(cfg))
    return 0


def stopped(err: BaseException, out: pathlib.Path | None) -> int:
    """Say why a bench command stopped, and its exit status: 2 for bad input, an unusable store
    or an environment fault, 1 for a run that stopped short, 130 for Ctrl-C and 143 for SIGTERM
    (the finished episodes are stored either way)."""
    if isinstance(err, KeyboardInterrupt):
        where = f" in {out / 'results.sqlite'}" if out is not None else ""
        how = "terminated (SIGTERM)" if isinstance(err, Terminated) else "interrupted"
        print(f"{how}: the finished episodes are stored{where}; run the same command again to go on",
              file=sys.stderr)
        return interrupt_status(err)
    print(f"error: {describe(err)}", file=sys.stderr)
    return 1 if isinstance(err, RunError) else 2


# what a bench command turns into an exit status
STOPS = (ConfigError, StoreError, RunError, KeyboardInterrupt, OSError, sqlite3.Error)


def check_out(out: pathlib.Path, writing: bool = True, allow_empty: bool = False) -> None:
    """An output folder that can be used, checked before anything is written: not a file, and
    (when ``writing``) a folder this process may create and write in; when only reporting
    (``writing`` False), a folder that exists and holds a results file, unless ``allow_empty``
    (then the folder only)."""
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file; it must be a folder (it holds results.sqlite, the tables and "
                          f"the report)")
    store = out / "results.sqlite"
    if store.is_dir():
        raise StoreError(f"{store} is a folder, not a results file: move it away or choose another --out")
    if store.exists() and not store.is_file():
        raise StoreError(f"{store} is not a regular file (a device, a pipe or a socket): move it away or choose "
                         f"another --out")
    if not writing:
        if not out.is_dir():
            raise StoreError(f"--no-run reports on {out}, which does not exist: nothing was run into it (run without "
                             f"--no-run, or give the --out of a run)")
        if not allow_empty and not (store.is_file() and store.stat().st_size > 0):
            raise StoreError(f"--no-run: {store} {'is empty' if store.exists() else 'does not exist'}, so every table "
                             f"would be empty; run without --no-run, or give --allow-empty to write empty tables")
    if writing and not can_write(out):
        existing = next(p for p in (out, *out.parents) if p.exists())
        raise ConfigError(f"--out {out}: cannot write into {existing} (permission denied); choose another --out")


def check_output_file(path: str | pathlib.Path, suffixes: tuple[str, ...], flag: str,
                      force: bool = False) -> pathlib.Path:
    """A file a recording will write, checked before the episode runs: it ends in one of
    ``suffixes``, is not a folder, does not exist (unless ``force``), is none of a results
    folder's own files, and its folder can be written; ``flag`` names the option in errors."""
    path = pathlib.Path(path)
    if path.suffix.lower() not in suffixes:
        raise ConfigError(f"{flag} {path}: the file must end in {' or '.join(suffixes)}")
    if path.is_dir():
        raise ConfigError(f"{flag} {path} is a folder; it must name a file")
    if path.name.startswith(("results.sqlite", ".lock", "config-")) and (path.parent / "results.sqlite").exists():
        raise ConfigError(f"{flag} {path} is one of the results folder's own files; choose another name")
    if path.exists() and not force:
        raise ConfigError(f"{flag} {path} exists; give --force to replace it, or another name")
    if not can_write(path.parent):
        raise ConfigError(f"{flag} {path}: cannot write into its folder (permission denied)")
    return path


def can_write(out: pathlib.Path) -> bool:
    """Whether this process may write in ``out``, or create it in the nearest folder that exists."""
    existing = next((p for p in (out, *out.parents) if p.exists()), None)
    return existing is not None and os.access(existing, os.W_OK | os.X_OK)


def local_workers(args: argparse.Namespace) -> int:
    """``--workers``, capped by this machine's cores and memory (with a warning); a Ray cluster's
    address sizes the run by the cluster instead."""
    from bench.runner import worker_cap

    ray = getattr(args, "ray", None)
    if ray not in (None, "local"):
        return args.workers
    n, warning = worker_cap(args.workers)
    if warning:
        print(warning, file=sys.stderr)
    return n


def entry(body: Callable[[list[str]], int]) -> Callable[..., int]:
    """A bench command's ``main``: ``body(argv)`` under :func:`pz.cli.guarded`."""
    def main(argv=None) -> int:
        return guarded(body, argv, extra=(StoreError,))

    main.__doc__ = body.__doc__
    return main
