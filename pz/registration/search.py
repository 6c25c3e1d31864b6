"""The search stage: starting poses near the guess for a track the prediction has run away from."""

from __future__ import annotations

import time

import numpy as np

from ..cloud import CellSet
from .clouds import Pyramid
from .config import RegistrationConfig
from .records import RegistrationTimes


def search(src: Pyramid, target: Pyramid, guess: np.ndarray, cfg: RegistrationConfig,
           times: RegistrationTimes) -> list[np.ndarray]:
    """The guess turned about O's vertical and shifted on a grid, scored by the share of the
    frame's points that land next to P; the best few distinct poses.

    The grid is centred where the frame's centroid would meet P's and spans P's extent, so it
    finds the object however far the prediction has run; turns stay near the guess, which
    keeps a box from being taken for itself turned by 90 degrees."""
    t0 = time.perf_counter()
    step = cfg.search.step
    tgt = np.asarray(target.levels[0].points)
    # P's occupied cells, grown by one: a point scores when it lands within about a cell of P
    cells = CellSet(tgt, step)
    p = np.asarray(src.levels[0].points)
    if len(p) > cfg.search.points:
        p = p[np.linspace(0, len(p) - 1, cfg.search.points).astype(int)]
    p = p @ guess[:3, :3].T + guess[:3, 3]
    c = p.mean(0)
    lo, hi = tgt.min(0), tgt.max(0)
    half = 0.5 * (hi - lo)
    offset = 0.5 * (lo + hi) - c
    offset[2] = 0.0  # the object stays on the floor: no vertical search
    g = np.arange(-1.0, 1.0 + 1e-9, step / max(half[:2].max(), step))
    yaws = np.radians(np.arange(cfg.search.yaw_deg[0], cfg.search.yaw_deg[1] + 1e-9, cfg.search.yaw_deg[2]))
    shifts = np.stack(np.meshgrid(g * half[0], g * half[1], [0.0], indexing="ij"), -1).reshape(-1, 3)
    cands, scores = [], []
    for yaw in yaws:
        cz, sz = np.cos(yaw), np.sin(yaw)
        Rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
        q = (p - c) @ Rz.T + c + offset
        hit = cells.contains((q[None] + shifts[:, None]).reshape(-1, 3)).reshape(len(shifts), -1).mean(1)
        for j in np.argsort(-hit)[: cfg.search.tries]:
            D = np.eye(4)
            D[:3, :3] = Rz
            D[:3, 3] = c + offset + shifts[j] - Rz @ c
            cands.append(D @ guess)
            scores.append(hit[j])
    order = np.argsort(-np.asarray(scores), kind="stable")
    best = []
    for i in order:  # distinct poses only: a shift of two cells or a turn of one step apart
        if all(np.linalg.norm(cands[i][:3, 3] - b[:3, 3]) > 2 * step or
               abs(np.trace(cands[i][:3, :3].T @ b[:3, :3]) - 3) > 1e-6 for b in best):
            best.append(cands[i])
        if len(best) == cfg.search.tries:
            break
    times.coarse_ms += 1e3 * (time.perf_counter() - t0)
    return best
