"""Whether the information gain points at real gain: each candidate view's EIG against its oracle gain.

``python -m bench.eig`` runs Paparazzo episodes of the configuration (the default preset's,
in the design's order) until at least ``--min-plans`` EIG evaluations have been seen. At each
one (a plan identical to one seen already, as two motions' first steps can be, counts once),
every candidate view that was scored gets its oracle gain: the ground-truth surface
points that view would see (the object where the estimate puts it, as for the EIG) that are
not yet within tau of P. Per plan it prints the Spearman correlation between EIG and oracle
gain, and the same for a uniform random score (RIS's choice, the floor), and how much of the
best view's gain the top-EIG view and a random view get. It is a measurement, not a target:
nothing in the method reads it.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

from bench import cli

# a ground-truth point counts as seen from a view when it is within this of the nearest one at its pixel
VISIBLE_M = 0.02


def visible(points: np.ndarray, T_cam: np.ndarray, K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Which ``points`` [N, 3] a camera at T_cam (camera -> points' frame) sees: in the image, in
    front, and within VISIBLE_M of the nearest point at their pixel (a z-buffer of the points). [N] bool."""
    Ti = np.linalg.inv(T_cam)
    q = points @ Ti[:3, :3].T + Ti[:3, 3]
    z = q[:, 2]
    out = np.zeros(len(points), bool)
    front = z > 0.05
    u = np.full(len(points), -1, np.int64)
    v = np.full(len(points), -1, np.int64)
    u[front] = np.floor(K[0, 0] * q[front, 0] / z[front] + K[0, 2]).astype(np.int64)
    v[front] = np.floor(K[1, 1] * q[front, 1] / z[front] + K[1, 2]).astype(np.int64)
    inside = front & (u >= 0) & (u < width) & (v >= 0) & (v < height)
    pix = v[inside] * width + u[inside]
    zbuf = np.full(width * height, np.inf)
    np.minimum.at(zbuf, pix, z[inside])
    out[inside] = z[inside] <= zbuf[pix] + VISIBLE_M
    return out


class Probe:
    """Reads the model and the world during an episode: the oracle gain of candidate views."""

    def __init__(self, world, tau: float):
        self.world, self.tau = world, tau
        self.pipe = None
        self.T_true_td = None  # the true object pose at the first detection
        self.plans: list[dict] = []

    def watch(self, k, step, pipe) -> None:
        self.pipe = pipe
        if step.frame.initialised:
            self.T_true_td = self.world.T_world_obj.copy()

    def oracle(self, T_O_cams: np.ndarray, cam) -> np.ndarray:
        """Per camera [V] (in O): the ground-truth points it sees that P does not yet cover within tau."""
        from scipy.spatial import cKDTree

        m = self.pipe.mapper
        A = np.linalg.inv(m.T_world_origin) @ self.T_true_td  # the true object frame -> O (rigid: fixed)
        gt = self.world.truth().gt_points @ A[:3, :3].T + A[:3, 3]
        d = cKDTree(m.cloud.points).query(gt, distance_upper_bound=self.tau)[0]
        new = d > self.tau
        return np.array([np.count_nonzero(visible(gt, T, cam.K, cam.width, cam.height) & new) for T in T_O_cams])


def probed_paparazzo(probe: Probe, **configs):
    """A Paparazzo policy that, at each fresh EIG, records the oracle gain of the views it scored."""
    from pz.policies import Paparazzo

    class Probed(Paparazzo):
        def eig(self, inp, which=None):
            out = super().eig(inp, which)
            idx = np.arange(len(self.views)) if which is None else np.flatnonzero(which)
            if inp.model is not None and len(inp.model) and len(idx) >= 3:
                gain = probe.oracle(self.views_in_O(inp.estimate.T_world_obj, idx), self.ctx.camera)
                probe.plans.append({"step": int(inp.obs.step), "eig": out[idx].tolist(), "gain": gain.tolist()})
            return out

    return Probed(**configs)


def plan_figures(eig: np.ndarray, gain: np.ndarray, rng: np.random.Generator) -> dict:
    """Spearman's rho of EIG and of a uniform random score against the oracle gain, and the share
    of the best view's gain that the top-EIG view and a random view get (NaN where undefined)."""
    from scipy.stats import spearmanr

    rand = rng.random(len(gain))
    flat = np.ptp(gain) == 0
    best = gain.max()
    return {
        "rho_eig": float("nan") if flat or np.ptp(eig) == 0 else float(spearmanr(eig, gain)[0]),
        "rho_random": float("nan") if flat else float(spearmanr(rand, gain)[0]),
        "top_eig_share": float(gain[np.argmax(eig)] / best) if best > 0 else float("nan"),
        "random_share": float(gain.mean() / best) if best > 0 else float("nan"),
        "views": len(gain),
    }


def _summary(xs) -> str:
    a = np.asarray([x for x in xs if x == x], np.float64)
    if not len(a):
        return "–"
    se = a.std(ddof=1) / np.sqrt(len(a)) if len(a) > 1 else float("nan")
    return f"median {np.median(a):+.3f}, mean {a.mean():+.3f} +- {se:.3f} (n = {len(a)})"


def _main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.eig", description=__doc__.split("\n\n")[0])
    cli.add_config_options(ap)
    cli.add_design_options(ap, methods="paparazzo")
    ap.add_argument("--min-plans", type=int, default=30, help="EIG evaluations to see (default 30)")
    ap.add_argument("--max-episodes", type=int, default=48, help="stop after this many episodes anyway")
    ap.add_argument("--out", default="out/eig", help="folder for eig_vs_oracle.json and .png (default out/eig)")
    ap.add_argument("--seed", type=int, default=0, help="the random scores' seed")
    args = ap.parse_args(argv)
    try:
        cfg, _ = cli.configured(args)
    except cli.STOPS as err:
        return cli.stopped(err, None)
    if args.print_config:
        return cli.print_config(cfg)
    from tqdm import tqdm

    from bench.runner import plan
    from pz.episode import run_episode
    from pz.sim import World

    rng = np.random.default_rng(args.seed)
    tasks = plan(cfg, ("paparazzo",))[: args.max_episodes]
    rows, seen = [], set()
    bar = tqdm(total=args.min_plans, desc="EIG plans", unit="plan")
    for task in tasks:
        k = task.key
        world = World(cfg.sim_config(k.scene, k.object, k.motion))
        probe = Probe(world, cfg.episode.tau)
        policy = probed_paparazzo(probe, **cfg.policy_configs("paparazzo"))
        res = run_episode(world, policy, task.seed, cfg.episode, cfg.pipeline_config("paparazzo"), watch=probe.watch)
        for pl in probe.plans:
            same = (tuple(pl["eig"]), tuple(pl["gain"]))
            if same in seen:  # two motions can share their first steps: one plan seen twice counts once
                continue
            seen.add(same)
            f = plan_figures(np.asarray(pl["eig"]), np.asarray(pl["gain"]), rng)
            rows.append({"scene": k.scene, "object": k.object, "motion": k.motion, "run": k.run, "step": pl["step"],
                         **f, "coverage_end": res.coverage})
        bar.n = min(len(rows), args.min_plans)
        bar.refresh()
        if len(rows) >= args.min_plans:
            break
    bar.close()
    print(f"{'scene':10s} {'object':9s} {'motion':6s} {'step':>4s} {'views':>5s} {'rho EIG':>8s} {'rho rand':>8s} "
          f"{'top EIG':>7s} {'random':>6s}")
    for r in rows:
        print(f"{r['scene']:10s} {r['object']:9s} {r['motion']:6s} {r['step']:4d} {r['views']:5d} "
              f"{r['rho_eig']:+8.3f} {r['rho_random']:+8.3f} {r['top_eig_share']:7.2f} {r['random_share']:6.2f}")
    print(f"\n{len(rows)} distinct EIG evaluations over "
          f"{len({(r['scene'], r['object'], r['motion'], r['run']) for r in rows})} episodes")
    print("Spearman rho, EIG vs oracle gain:            " + _summary(r["rho_eig"] for r in rows))
    print("Spearman rho, uniform random (RIS) vs gain:  " + _summary(r["rho_random"] for r in rows))
    print("share of the best view's gain, top-EIG view: " + _summary(r["top_eig_share"] for r in rows))
    print("share of the best view's gain, random view:  " + _summary(r["random_share"] for r in rows))
    out = pathlib.Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "eig_vs_oracle.json").write_text(json.dumps({"config": cfg.describe(), "plans": rows}, indent=1))
    _plot(out / "eig_vs_oracle.png", rows)
    print(f"wrote {out / 'eig_vs_oracle.json'} and {out / 'eig_vs_oracle.png'}")
    return 0 if len(rows) >= args.min_plans else 1


def _plot(path: pathlib.Path, rows) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.2))
    bins = np.linspace(-1, 1, 21)
    for key, label in (("rho_eig", "EIG"), ("rho_random", "uniform random (RIS)")):
        ax.hist([r[key] for r in rows if r[key] == r[key]], bins=bins, alpha=0.6, label=label)
    ax.set_xlabel("Spearman rho against the oracle gain, per plan")
    ax.set_ylabel("plans")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


main = cli.entry(_main)

if __name__ == "__main__":
    sys.exit(main())
