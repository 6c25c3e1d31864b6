"""What makes an episode easy, measured without running a method: ``python -m bench.difficulty``.

Two tables, for the built-in scenes and objects or your own (``--scenes``, ``--objects`` take
names or mesh files):

- **objects**: for each object, the share of its outer surface that a camera above the floor
  can see (the most coverage any method reaches, ``pz.sim.objects.seen_share``), and the share
  of that visible surface seen by one view at 2 m and by a ring of views at the agent's camera
  height 1.5-2.5 m from it (where Tracking-Only keeps the object);
- **motions**: for each scene and motion, the object's motion alone for ``--steps`` steps
  (the agent standing where the episode places it): collisions and how far the body turns, the
  object's sides coming into view for free (mean over objects and ``--seeds`` seeds).

docs/results/2026-12-23-difficulty.md reads them beside the paper's baselines.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys

import numpy as np

from bench import cli
from bench.presets import choose
from pz.config import ConfigError

TO_DISTANCES = (1.5, 2.0, 2.5)  # m: the distances Tracking-Only keeps (docs/benchmark.md)
AZIMUTHS = 36


def object_row(name: str, camera_height: float, samples: int = 40_000) -> dict:
    """The object's ceiling, and what one view and Tracking-Only's ring of views see of its visible surface."""
    from pz.sim.objects import ground_truth_views, load_object, raycasting_scene, seen_from, seen_share

    mesh = load_object(name, ground_truth="visible").mesh
    pts, _, nrm, _ = mesh.sample_surface(samples, np.random.default_rng(1))
    scene = raycasting_scene(mesh, floor=True)
    visible = seen_from(scene, pts, nrm, ground_truth_views(mesh, "visible"))
    lo, hi = mesh.bounds()
    cx, cy = (lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2
    az = np.linspace(0, 2 * np.pi, AZIMUTHS, endpoint=False)
    ring = seen_from(scene, pts, nrm, [(cx + r * math.cos(a), cy + r * math.sin(a), camera_height)
                                       for r in TO_DISTANCES for a in az])
    one = seen_from(scene, pts, nrm, [(cx + 2.0, cy, camera_height)])
    return {"object": name, "ceiling": 100 * seen_share(name), "one_view": 100 * one[visible].mean(),
            "to_ring": 100 * ring[visible].mean()}


def motion_row(scene: str, motion: str, objects, steps: int, seeds: int, sim) -> dict:
    """Collisions and body turn of the object's motion alone, mean over objects and seeds."""
    from pz.sim import World

    bounces, turn = [], []
    for obj in objects:
        cfg = dataclasses.replace(sim, scene=scene, object=obj, motion=dataclasses.replace(sim.motion, kind=motion),
                                  camera=dataclasses.replace(sim.camera, width=16, height=16))
        w = World(cfg)
        for seed in range(seeds):
            w.reset(seed)
            total, yaw = 0.0, w.obj.yaw
            for _ in range(steps):
                w.move_object()
                total += abs((w.obj.yaw - yaw + math.pi) % (2 * math.pi) - math.pi)
                yaw = w.obj.yaw
            bounces.append(w.obj.bounces)
            turn.append(math.degrees(total))
    return {"scene": scene, "motion": motion, "bounces": float(np.mean(bounces)), "turn_deg": float(np.mean(turn))}


def _main(argv) -> int:
    from pz.sim import MOTIONS, OBJECTS, SCENES, SimConfig

    ap = argparse.ArgumentParser(prog="python -m bench.difficulty", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenes", default=",".join(SCENES), help="scene names or mesh files, comma-separated")
    ap.add_argument("--objects", default=",".join(OBJECTS), help="object names or mesh files, comma-separated")
    ap.add_argument("--motions", default=",".join(MOTIONS), help="motions, comma-separated")
    ap.add_argument("--steps", type=int, default=500, help="steps of the object's motion (default: the paper's 500)")
    ap.add_argument("--seeds", type=int, default=3, help="seeds per scene, object and motion")
    args = ap.parse_args(argv)
    scenes, objects = ([n.strip() for n in getattr(args, k).split(",") if n.strip()] for k in ("scenes", "objects"))
    motions = choose("motion", args.motions, MOTIONS)
    if args.steps < 1 or args.seeds < 1:
        raise ConfigError("--steps and --seeds must be at least 1")
    sim = SimConfig()
    print(f"objects (camera {sim.camera.height_m} m above the floor): % of the outer surface that can be seen; "
          f"% of that seen from one view at 2 m and from {len(TO_DISTANCES)} x {AZIMUTHS} views at "
          f"{TO_DISTANCES[0]}-{TO_DISTANCES[-1]} m")
    for name in objects:
        r = object_row(name, sim.camera.height_m)
        print(f"  {r['object']:10s} ceiling {r['ceiling']:5.1f} %   one view {r['one_view']:5.1f} %   "
              f"Tracking-Only's ring {r['to_ring']:5.1f} %", flush=True)
    print(f"motions ({args.steps} steps, the object alone, mean over {len(objects)} objects x {args.seeds} seeds): "
          "collisions, body turn")
    for motion in motions:
        for scene in scenes:
            r = motion_row(scene, motion, objects, args.steps, args.seeds, sim)
            print(f"  {motion:4s} {scene:10s} {r['bounces']:5.1f} collisions  {r['turn_deg']:6.0f} deg turned",
                  flush=True)
    return 0


main = cli.entry(_main)

if __name__ == "__main__":
    sys.exit(main())
