"""``python -m pz.sim``: list the built-in assets, or run a demo episode and write PNGs.

    python -m pz.sim --list
    python -m pz.sim demo --scene apartment --object crate --motion bb --steps 200 --out out/demo
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from ..cli import guarded
from ..config import ConfigError
from .agent import Action, CameraConfig
from .motion import MOTION_NAMES, MotionConfig
from .objects import OBJECTS, load_object, seen_share
from .scenes import SCENES, load_scene
from .world import SimConfig, World


def _list() -> None:
    print("scenes (procedural; they stand in for the paper's Gibson/Matterport scans):")
    for name in SCENES:
        s = load_scene(name)
        print(f"  {name:10s} {s.floor_area:6.1f} m2 floor  {s.description}")
    print("objects (and the share of each one's outer surface that a camera above the floor can see):")
    for name in OBJECTS:
        o = load_object(name)
        print(f"  {name:10s} {100 * seen_share(name):5.1f} %  {o.description}")
    print("motions:")
    for k, v in MOTION_NAMES.items():
        print(f"  {k:10s} {v}")


class RandomAgent:
    """Seeded random actions, mostly forward; turns away for a few steps after a collision."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)
        self.turning = 0

    def act(self, obs) -> Action:
        if obs.collided:
            self.turning = int(self.rng.integers(3, 10))
        if self.turning:
            self.turning -= 1
            return Action.TURN_LEFT
        return Action(self.rng.choice([1, 1, 1, 2, 3, 0]))


class ScriptedAgent:
    """Forward until a collision, then a quarter turn left; a fixed, repeatable walk."""

    def __init__(self, seed: int = 0):
        self.turning = 0

    def act(self, obs) -> Action:
        if obs.collided:
            self.turning = 9
        if self.turning:
            self.turning -= 1
            return Action.TURN_LEFT
        return Action.FORWARD


def _demo(args) -> int:
    import cv2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon
    from tqdm import tqdm

    from .topdown import topdown_image

    if args.steps < 0:
        raise ConfigError(f"--steps must be 0 or more, got {args.steps}")
    if args.seed < 0:
        raise ConfigError(f"--seed must be a non-negative integer, got {args.seed}")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file; it must be a folder (it gets topdown.png, frames.png, frames/)")
    try:
        cfg = SimConfig(scene=args.scene, object=args.object, motion=MotionConfig(kind=args.motion),
                        camera=CameraConfig(width=args.width, height=args.width))
    except ValueError as err:
        raise ConfigError(f"--width: {err}") if "camera size" in str(err) else ConfigError(str(err)) from err
    world = World(cfg)
    agent = (RandomAgent if args.agent == "random" else ScriptedAgent)(args.seed)
    recorder = None
    if args.rerun:  # the recorder lives outside pz (it needs rerun-sdk): loaded only when asked for
        from viz.recording import RerunRecorder

        recorder = RerunRecorder(args.rerun, name=f"demo_{args.scene}_{args.object}_{args.motion}_{args.seed}")
    (out / "frames").mkdir(parents=True, exist_ok=True)

    obs = world.reset(args.seed)
    if recorder is not None:
        recorder.start(world, None)
        recorder.log_frame(0, obs, world.truth())
    agent_xy, obj_poses, visible = [obs.agent.xy], [world.truth().object_state.pose()], [obs.mask.mean()]
    keep = set(np.linspace(0, args.steps, 6).astype(int).tolist())
    frames = {0: obs}
    for _ in tqdm(range(args.steps), desc=f"{args.scene}/{args.object}/{args.motion}", unit="step"):
        obs = world.step(agent.act(obs))
        agent_xy.append(obs.agent.xy)
        obj_poses.append(world.truth().object_state.pose())
        visible.append(obs.mask.mean())
        if recorder is not None:
            recorder.log_frame(obs.step, obs, world.truth())
        if obs.step in keep:
            frames[obs.step] = obs
    agent_xy, obj_poses = np.array(agent_xy), np.array(obj_poses)

    # sample frames: RGB | depth | mask overlay, one row per sampled step
    rows = []
    for k in sorted(frames):
        f = frames[k]
        d = cv2.applyColorMap((np.clip(f.depth / 5.0, 0, 1) * 255).astype(np.uint8), cv2.COLORMAP_VIRIDIS)[..., ::-1]
        d[f.depth == 0] = 0
        m = f.rgb.copy()
        m[f.mask] = (0.45 * m[f.mask] + np.array([0, 140, 255]) * 0.55).astype(np.uint8)
        row = np.hstack([f.rgb, d, m])
        cv2.putText(row, f"step {k}", (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
        rows.append(row)
        cv2.imwrite(str(out / "frames" / f"step{k:04d}_rgb.png"), f.rgb[..., ::-1])
        cv2.imwrite(str(out / "frames" / f"step{k:04d}_depth_mm.png"), (f.depth * 1000).astype(np.uint16))
        cv2.imwrite(str(out / "frames" / f"step{k:04d}_mask.png"), f.mask.astype(np.uint8) * 255)
    cv2.imwrite(str(out / "frames.png"), np.vstack(rows)[..., ::-1])

    # top-down map with both trajectories
    img, ext = topdown_image(world.scene)
    fig, ax = plt.subplots(figsize=(10, 10 * (ext[3] - ext[2]) / (ext[1] - ext[0]) + 0.5))
    ax.imshow(img, extent=ext)
    for i in range(0, len(obj_poses), max(1, len(obj_poses) // 12)):
        x, y, yaw = obj_poses[i]
        ax.add_patch(Polygon(world.footprint_world(x, y, yaw), closed=True, fill=False, ec="tab:orange", lw=1,
                             alpha=0.35 + 0.65 * i / len(obj_poses)))
    ax.plot(obj_poses[:, 0], obj_poses[:, 1], "-", c="tab:orange", lw=2, label="object")
    ax.plot(agent_xy[:, 0], agent_xy[:, 1], "-", c="tab:blue", lw=2, label="agent")
    ax.plot(*agent_xy[0], "o", c="tab:blue", ms=8)
    ax.plot(*obj_poses[0, :2], "o", c="tab:orange", ms=8)
    a = world.agent
    ax.arrow(a.x, a.y, 0.4 * math.cos(a.yaw), 0.4 * math.sin(a.yaw), width=0.04, color="tab:blue")
    ax.set_title(f"{args.scene} / {args.object} / {MOTION_NAMES[args.motion]}: {args.steps} steps, seed {args.seed}")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.legend(loc="upper right")
    fig.tight_layout()
    fig.savefig(out / "topdown.png", dpi=100)
    plt.close(fig)

    summary = {"scene": args.scene, "object": args.object, "motion": args.motion, "steps": args.steps,
               "seed": args.seed, "agent": args.agent, "visible_steps": int((np.array(visible) > 0).sum()),
               "object_path_m": float(np.linalg.norm(np.diff(obj_poses[:, :2], axis=0), axis=1).sum())}
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    if recorder is not None:
        recorder.close()
        print(f"wrote {recorder.path}")
    print(f"wrote {out / 'topdown.png'}, {out / 'frames.png'} and {out / 'frames'}/")
    print(json.dumps(summary))
    return 0


def main(argv=None) -> int:
    return guarded(_main, argv)


def _main(argv) -> int:
    p = argparse.ArgumentParser(prog="python -m pz.sim", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--list", action="store_true", help="print the built-in scenes, objects and motions")
    sub = p.add_subparsers(dest="cmd")
    d = sub.add_parser("demo", help="run an episode with a random or scripted agent and write PNGs")
    d.add_argument("--scene", default="apartment", help="built-in scene name or mesh file (OBJ/PLY/GLB)")
    d.add_argument("--object", default="crate", help="built-in object name or mesh file (OBJ/PLY/GLB)")
    d.add_argument("--motion", default="bb", choices=list(MOTION_NAMES), help="object motion pattern")
    d.add_argument("--agent", default="random", choices=["random", "scripted"], help="who drives the agent")
    d.add_argument("--steps", type=int, default=200, help="number of steps after the first frame")
    d.add_argument("--seed", type=int, default=0, help="episode seed (placement, object motion, agent)")
    d.add_argument("--width", type=int, default=512, help="image width and height in pixels")
    d.add_argument("--out", default="out/demo", help="output folder for the PNGs and summary.json")
    d.add_argument("--rerun", metavar="FILE.rrd", help="also a Rerun recording of the frames and both trajectories")
    args = p.parse_args(argv)
    if args.list:
        _list()
        return 0
    if args.cmd == "demo":
        return _demo(args)
    p.print_help()
    return 2


if __name__ == "__main__":
    sys.exit(main())
