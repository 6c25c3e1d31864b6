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
