"""Pictures of one episode: the top-down map with the object's true and estimated paths, the
agent's path coloured by mode, and the views Mapping Mode chose (as in the paper's figures)."""

from __future__ import annotations

import pathlib

import numpy as np

_MODE_COLOURS = {"tracking": "tab:blue", "mapping": "tab:red", "random": "tab:gray"}


def episode_map(result, occupancy, path, chosen=(), title: str = "") -> None:
    """Write the top-down picture of an ``EpisodeResult`` on the scene's ``occupancy`` to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.0, 6.0), dpi=110)
    ny, nx = occupancy.shape
    x0, y0 = occupancy.origin
    ext = (x0, x0 + nx * occupancy.resolution, y0, y0 + ny * occupancy.resolution)
    ax.imshow(occupancy.occupied, origin="lower", extent=ext, cmap="Greys", alpha=0.6, interpolation="nearest")
    true = result.T_world_obj_true[:, :2, 3]
    ax.plot(true[:, 0], true[:, 1], color="black", lw=1.5, label="object (true)")
    est = result.T_world_obj_est[:, :2, 3]
    ok = np.isfinite(est).all(1)
    if ok.any():
        ax.plot(est[ok, 0], est[ok, 1], color="tab:orange", lw=1.0, ls="--", label="object (estimated)")
    a = result.agent_xy_yaw
    ax.plot(a[:, 0], a[:, 1], color="0.6", lw=0.6)
    for mode, colour in _MODE_COLOURS.items():
        sel = np.array([m == mode for m in result.modes])
        if sel.any():
            ax.scatter(a[sel, 0], a[sel, 1], s=6, color=colour, label=f"agent, {mode}")
    if len(chosen):
        c = np.asarray(chosen)[:, 1:4]
        ax.quiver(c[:, 0], c[:, 1], np.cos(c[:, 2]), np.sin(c[:, 2]), color="tab:green", scale=25, width=0.004,
                  label="chosen views")
    lo = np.minimum(true.min(0), a[:, :2].min(0)) - 1.0
    hi = np.maximum(true.max(0), a[:, :2].max(0)) + 1.0
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or f"{result.method}, seed {result.seed}: coverage {result.coverage:.1f} %", fontsize=9)
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    pathlib.Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)


def reconstructions(panels, path, title: str = "", max_points: int = 8000) -> None:
    """Write point clouds side by side to ``path``: ``panels`` is [(label, points [N, 3],
    colours [N, 3] in [0, 1] or None)], all in the same (the true object's) frame; each is drawn
    from two opposite sides (upper and lower row), on the same axes, at most ``max_points``
    points each (evenly thinned)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    clouds = [np.asarray(p, float).reshape(-1, 3) for _, p, _ in panels]
    every = np.concatenate([c for c in clouds if len(c)] or [np.zeros((1, 3))])
    lo, hi = every.min(0), every.max(0)
    centre, half = 0.5 * (lo + hi), 0.5 * max(float((hi - lo).max()), 1e-3)
    fig = plt.figure(figsize=(3.0 * len(panels), 6.0), dpi=110)
    for j, ((label, _, colours), pts) in enumerate(zip(panels, clouds)):
        keep = np.linspace(0, len(pts) - 1, min(len(pts), max_points)).astype(int) if len(pts) else []
        c = "0.5" if colours is None or not len(pts) else np.clip(np.asarray(colours, float)[keep], 0.0, 1.0)
        for row, azim in enumerate((45.0, 225.0)):
            ax = fig.add_subplot(2, len(panels), row * len(panels) + j + 1, projection="3d")
            if len(pts):
                ax.scatter(*pts[keep].T, c=c, s=1.0, depthshade=False)
            ax.set_xlim(centre[0] - half, centre[0] + half)
            ax.set_ylim(centre[1] - half, centre[1] + half)
            ax.set_zlim(centre[2] - half, centre[2] + half)
            ax.set_box_aspect((1, 1, 1))
            ax.view_init(elev=20.0, azim=azim)
            ax.set_axis_off()
            if row == 0:
                ax.set_title(label, fontsize=9)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    pathlib.Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
