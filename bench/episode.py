"""One episode, to watch: ``python -m bench.episode SCENE OBJECT MOTION METHOD``.

Runs one episode of a preset (the default's unless ``--preset``; ``--config`` and ``--set`` as
``bench.tables`` takes them), prints its figures, and with

- ``--rerun FILE.rrd`` saves a Rerun recording of it (offline, no display needed; open it with
  ``rerun FILE.rrd``), ``--rerun-spawn`` streams it to a viewer it starts instead;
- ``--video FILE.mp4`` (or ``.gif``) writes the camera beside a top-down view, one frame a step.

``--seed`` defaults to the preset's, so the episode is the tables' run 0 of that cell: the
same numbers, recorded or not. docs/recording.md lists what a recording holds.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from bench import cli
from bench.config import METHODS
from bench.presets import resolve
from bench.store import EpisodeKey
from pz.config import ConfigError


def observers(args: argparse.Namespace, name: str) -> list:
    """The recordings ``--rerun``, ``--rerun-spawn`` and ``--video`` ask for (none: an empty list)."""
    out = []
    force = getattr(args, "force", False)
    if getattr(args, "rerun", None):
        cli.check_output_file(args.rerun, (".rrd",), "--rerun", force)
    if getattr(args, "video", None):
        from viz.video import FORMATS

        cli.check_output_file(args.video, FORMATS, "--video", force)
    if getattr(args, "rerun", None) or getattr(args, "rerun_spawn", False):
        from viz.recording import RerunRecorder

        out.append(RerunRecorder(args.rerun, spawn=args.rerun_spawn, name=name, cloud_every=args.cloud_every))
    if getattr(args, "video", None):
        from viz.video import VideoRecorder

        out.append(VideoRecorder(args.video))
    return out


def add_recording_options(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--rerun", metavar="FILE.rrd", help="save a Rerun recording of the episode")
    ap.add_argument("--rerun-spawn", action="store_true", help="stream the recording to a Rerun viewer it starts")
    ap.add_argument("--cloud-every", type=int, default=5, metavar="N",
                    help="log P and the Gaussian model every N steps where they changed (default 5)")
    ap.add_argument("--video", metavar="FILE.mp4", help="write a video (.mp4 or .gif) of RGB beside a top-down view")
    ap.add_argument("--force", action="store_true", help="replace a recording or video that exists already")


def _main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.episode", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("scene")
    ap.add_argument("object")
    ap.add_argument("motion")
    ap.add_argument("method", help=f"one of {', '.join(METHODS)}")
    ap.add_argument("--seed", type=int, default=None, help="the episode's seed (default: the preset's, its run 0)")
    cli.add_config_options(ap)
    add_recording_options(ap)
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    if args.method not in METHODS:
        raise ConfigError(f"unknown method {args.method!r}; valid: {', '.join(METHODS)}")
    cfg = resolve(args.preset, args.config, args.set)  # any scene and object, not only the design's pairs
    if args.print_config:
        return cli.print_config(cfg)
    if args.seed is not None and args.seed < 0:
        raise ConfigError(f"--seed must be a non-negative integer, got {args.seed}")
    seed = cfg.seed if args.seed is None else args.seed
    from tqdm import tqdm

    from bench.runner import Task, episode

    key = EpisodeKey(method=args.method, scene=args.scene, object=args.object, motion=args.motion, run=0,
                     config_hash=cfg.config_hash(args.method))
    name = f"{args.method}_{args.scene}_{args.object}_{args.motion}_seed{seed}"
    from bench.config import Design
    from bench.runner import preflight

    # the episode's meshes and start checked before a recording's file is made
    one = dataclasses.replace(cfg, seed=seed, design=Design(scenes=(args.scene,), objects=(args.object,),
                                                             motions=(args.motion,), runs=1))
    preflight(one, progress=not args.quiet)
    obs = observers(args, name)
    with tqdm(total=cfg.episode.steps, desc=f"{args.method} {args.scene}/{args.object}/{args.motion}", unit="step",
              disable=args.quiet, file=sys.stderr) as bar:
        r, _, _ = episode(cfg, Task(key=key, seed=seed), observers=obs, progress=bar.update)
    m = r.summary()
    print(f"{METHODS[args.method]} on {args.scene} / {args.object} / {args.motion}, seed {seed}, {cfg.name} preset: "
          f"coverage {m['coverage']:.2f} %, AUC {m['auc']:.3f}, completeness {m['completeness_cm']:.2f} cm, "
          f"{m['measured']} of {m['detected']} detected frames registered, {m['mapping_steps']} steps in Mapping Mode")
    for o in obs:
        where = getattr(o, "path", None)
        if where is not None:
            print(f"wrote {where}")
    print(json.dumps({k: v for k, v in m.items() if k != "ms_per_step"}, default=float))
    return 0


main = cli.entry(_main)

if __name__ == "__main__":
    sys.exit(main())
