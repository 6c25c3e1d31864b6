"""Public splatting functions: render, its backward, Fisher information and FisherRF's EIG.

All take and return NumPy arrays; Taichi stays inside ``render``. Pipeline per camera:
project every Gaussian (EWA, 0.3 dilation, 3-sigma square footprint), sort the visible
ones by depth, bin them into 16x16 tiles (each tile's list in depth order), then
composite front to back per tile.
"""

from __future__ import annotations

import dataclasses
import os
import threading

import numpy as np

from . import kernels as kn
from .types import Camera, GaussianGrads, Gaussians, RenderResult


@dataclasses.dataclass(kw_only=True)
class _Frame:
    """Everything one camera's pass produced, kept for the backward and Fisher passes."""

    cam: Camera
    cam_vec: np.ndarray  # [9] fx, fy, cx, cy, t (3), near, far
    Rcw: np.ndarray  # [3, 3] float32
    order: np.ndarray  # [M] visible Gaussians in depth order
    pair_start: np.ndarray  # [N] each Gaussian's first pair (pairs laid out Gaussian by Gaussian, index order)
    pair_count: np.ndarray  # [N] its pairs (0: culled)
    tile_start: np.ndarray  # [n_tiles + 1]
    tile_pair: np.ndarray  # [pairs, 2] (Gaussian, pair id) at each tile-major position
    proj: np.ndarray  # [N, REC] each Gaussian's projected record (rows of culled ones undefined)
    work: np.ndarray  # tiles dealt to workers
    work_start: np.ndarray  # [workers + 1]
    tiles_x: int
    out: np.ndarray  # [H, W, 5] rgb, depth, alpha


class _Scratch(threading.local):
    """Buffers that live for one call only (tile boxes, depth keys, pair buffers), kept
    between calls so that large arrays are not allocated, and paged in, every time.
    Contents are undefined; one set per thread."""

    def __init__(self):
        self.buffers: dict[str, np.ndarray] = {}

    def take(self, name: str, shape: tuple, dtype) -> np.ndarray:
        size = int(np.prod(shape)) * np.dtype(dtype).itemsize
        buf = self.buffers.get(name)
        if buf is None or buf.nbytes < size:
            buf = self.buffers[name] = np.empty(max(size, 64), np.uint8)
        return buf[:size].view(dtype).reshape(shape)


_SCRATCH = _Scratch()


def _workers() -> int:
    return max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))


def _deal(tile_cost: np.ndarray, n_workers: int) -> tuple[np.ndarray, np.ndarray]:
    """Tiles with work, dealt to workers in snake order of decreasing cost (balanced loads)."""
    tiles = np.flatnonzero(tile_cost)
    tiles = tiles[np.argsort(-tile_cost[tiles], kind="stable")]
    r = np.arange(len(tiles)) % (2 * n_workers)
    owner = np.where(r < n_workers, r, 2 * n_workers - 1 - r)
    order = np.argsort(owner, kind="stable")
    work = tiles[order].astype(np.int32)
    work_start = np.searchsorted(owner[order], np.arange(n_workers + 1)).astype(np.int32)
    return work, work_start


# placeholders for the raster kernel's arguments that a pass does not use
_NO_F2, _NO_F3, _NO_U2 = np.zeros((1, 1), np.float32), np.zeros((1, 1, 1), np.float32), np.zeros((1, 1), np.uint8)


def _depth_order(depth_key: np.ndarray, n_visible: int) -> np.ndarray:
    """The visible Gaussians (finite keys, all > 0) front to back, ties by index: [n_visible] int32.

    A fast unstable sort, then each run of equal depths put in index order by odd-even
    transposition over the tied neighbours only (float32 depths tie often: about a thousand
    pairs among 100k Gaussians, in runs of two or three). Longer runs (a layer of Gaussians at
    one depth) go to an exact sort of (depth bits, index) keys instead."""
    order = np.argsort(depth_key)[:n_visible].astype(np.int32)
    z = np.take(depth_key, order)
    tied = np.flatnonzero(z[1:] == z[:-1])  # k: z[k] == z[k + 1]
    if not len(tied):
        return order
    by_parity = [tied[tied % 2 == 0], tied[tied % 2 == 1]]  # pairs of one parity never overlap
    for _ in range(8):  # a run of length L is in order after L passes
        swapped = False
        for k in by_parity:
            k = k[order[k] > order[k + 1]]
            if len(k):
                first = order[k]
                order[k] = order[k + 1]
                order[k + 1] = first
                swapped = True
        if not swapped:
            return order
    # positive floats order like their bit patterns: unique keys, so any sort is exact
    key = (z.view(np.uint32).astype(np.uint64) << np.uint64(32)) | order.astype(np.uint64)
    return np.take(order, np.argsort(key))


def _f32(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.float32)


def _check_camera(cam: Camera) -> None:
    if not isinstance(cam, Camera):
        raise TypeError(f"expected a render.Camera, got {type(cam).__name__}")


def _forward(g: Gaussians, cam: Camera) -> _Frame:
    K = kn.build()
    _check_camera(cam)
    n = len(g)
    W, H = cam.width, cam.height
    tiles_x, tiles_y = (W + kn.TILE - 1) // kn.TILE, (H + kn.TILE - 1) // kn.TILE
    Rcw = np.ascontiguousarray(cam.T_cam_world[:3, :3], np.float32)
    t = cam.T_cam_world[:3, 3]
    cam_vec = np.array([cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2], t[0], t[1], t[2], cam.near, cam.far],
                       np.float32)
    proj = np.empty((max(n, 1), kn.REC), np.float32)  # kept by the frame for the backward and Fisher passes
    rect = _SCRATCH.take("rect", (max(n, 1), 5), np.int32)  # the projection writes every row's count
    depth_key = _SCRATCH.take("depth", (n,), np.float32)  # and every key (+inf: culled)
    if n:
        K.project(g.means, g.quats, g.log_scales, g.opacity_logits, g.rgb, cam_vec, Rcw, int(g.isotropic), W, H,
                  proj, rect, depth_key)
    order = _depth_order(depth_key, int(np.count_nonzero(rect[:n, 4])))
    rect_sorted = np.take(rect, order, axis=0)  # np.take: several times faster than fancy indexing here
    pair_count = rect[:n, 4].copy()
    pair_start = np.cumsum(pair_count, dtype=np.int32) - pair_count
    n_pairs = int(pair_count.sum())
    tile_start = np.zeros(tiles_x * tiles_y + 1, np.int32)
    tile_pair = np.empty((max(n_pairs, 1), 2), np.int32)
    if len(order):
        cursor = np.zeros((_workers(), tiles_x * tiles_y), np.int32)
        K.bin_tiles(order, rect_sorted, pair_start, tiles_x, cursor, tile_start, tile_pair)
    work, work_start = _deal(np.diff(tile_start), _workers())
    out = np.zeros((H, W, 5), np.float32)
    if len(work):
        K.raster(kn.FORWARD, proj, tile_start, tile_pair, work, work_start, tiles_x, W, H, out, _NO_F3, _NO_F2,
                 _NO_F2, _NO_U2, _NO_F2)
    out.flags.writeable = False  # handed out as views; the backward and Fisher passes read it
    return _Frame(
        cam=cam,
        cam_vec=cam_vec,
        Rcw=Rcw,
        order=order,
        pair_start=pair_start,
        pair_count=pair_count,
        tile_start=tile_start,
        tile_pair=tile_pair,
        proj=proj,
        work=work,
        work_start=work_start,
        tiles_x=tiles_x,
        out=out,
    )


def render(g: Gaussians, cam: Camera) -> RenderResult:
    """rgb [H, W, 3], expected depth [H, W] (sum of w z), silhouette alpha [H, W]; float32,
    read-only views into one [H, W, 5] buffer (copy them to change them)."""
    f = _forward(g, cam)
    return RenderResult(rgb=f.out[..., :3], depth=f.out[..., 3], alpha=f.out[..., 4], frame=(f, id(g)))


def render_backward(g: Gaussians, cam: Camera, d_rgb: np.ndarray, d_depth: np.ndarray,
                    d_alpha: np.ndarray, forward: RenderResult | None = None) -> GaussianGrads:
    """Gradient of a loss w.r.t. every Gaussian parameter, given dL/d(rgb [H,W,3], depth [H,W],
    alpha [H,W]) of ``render(g, cam)``; float32, same shapes as the parameters.

    ``forward``: that render's result, to reuse its pass instead of rendering again (it must
    come from the same ``g`` and ``cam``, unchanged since).
    """
    H, W = cam.height, cam.width
    for name, a, shape in (("d_rgb", d_rgb, (H, W, 3)), ("d_depth", d_depth, (H, W)), ("d_alpha", d_alpha, (H, W))):
        if np.shape(a) != shape:
            raise ValueError(f"{name} must have shape {shape}, got {np.shape(a)}")
    if forward is not None and forward.frame is not None:
        f, owner = forward.frame
        if owner != id(g) or f.cam is not cam:
            raise ValueError("forward= comes from another Gaussian set or camera")
    else:
        f = _forward(g, cam)
    grad = np.zeros((len(g), g.n_params), np.float32)  # Gaussians.flat's layout
    if len(f.order):
        K = kn.build()
        pair_grad = _SCRATCH.take("pairs", (len(f.tile_pair), kn.GRAD2D), np.float32)  # every pair is written
        K.raster(kn.BACKWARD, f.proj, f.tile_start, f.tile_pair, f.work, f.work_start, f.tiles_x, W, H, f.out,
                 _f32(d_rgb), _f32(d_depth), _f32(d_alpha), _NO_U2, pair_grad)
        K.reduce_pairs(0, int(g.isotropic), f.pair_start, f.pair_count, pair_grad, g.means, g.quats,
                       g.log_scales, g.opacity_logits, f.cam_vec, f.Rcw, grad)
    return GaussianGrads.from_flat(grad, g.isotropic)


def fisher(g: Gaussians, cams: Camera | list[Camera], masks=None) -> np.ndarray:
    """Diagonal Fisher information per Gaussian and parameter: [n_cams, N, P] (or [N, P] for one camera).

    For each camera, the sum over pixels (inside its mask, if given) and over the r, g, b and
    depth channels of the squared derivative of the rendered value. Parameters are laid out
    as ``Gaussians.flat`` (means, quats, log-scales, opacity logit, rgb).
    """
    single = isinstance(cams, Camera)
    cams = [cams] if single else list(cams)
    if masks is None:
        masks = [None] * len(cams)
    elif single:
        masks = [masks]
    if len(masks) != len(cams):
        raise ValueError(f"{len(masks)} masks for {len(cams)} cameras")
    K = kn.build()
    out = np.zeros((len(cams), len(g), g.n_params), np.float32)  # Gaussians.flat's layout
    for c, (cam, mask) in enumerate(zip(cams, masks)):
        f = _forward(g, cam)
        if not len(f.order):
            continue
        if mask is None:
            m = np.ones((cam.height, cam.width), np.uint8)
        else:
            m = np.asarray(mask)
            if m.shape != (cam.height, cam.width):
                raise ValueError(f"mask must have shape {(cam.height, cam.width)}, got {m.shape}")
            m = m.astype(np.uint8)
        pair_fish = _SCRATCH.take("pairs", (len(f.tile_pair), kn.FISH), np.float32)  # every pair is written
        K.raster(kn.FISHER, f.proj, f.tile_start, f.tile_pair, f.work, f.work_start, f.tiles_x, cam.width,
                 cam.height, f.out, _NO_F3, _NO_F2, _NO_F2, m, pair_fish)
        K.reduce_pairs(1, int(g.isotropic), f.pair_start, f.pair_count, pair_fish, g.means, g.quats,
                       g.log_scales, g.opacity_logits, f.cam_vec, f.Rcw, out[c])
    return out[0] if single else out


def eig(H_cand: np.ndarray, H_train: np.ndarray, lam: float = 1e-6) -> np.ndarray:
    """FisherRF's expected information gain: sum(H_cand / (H_train + lam)) over Gaussians and
    parameters; H_cand [..., N, P], H_train [N, P]; one score per leading index."""
    H_cand, H_train = np.asarray(H_cand), np.asarray(H_train)
    if H_cand.shape[-2:] != H_train.shape:
        raise ValueError(f"H_cand {H_cand.shape} does not end with H_train's shape {H_train.shape}")
    if lam <= 0:
        raise ValueError(f"lam must be positive, got {lam}")
    return (H_cand / (H_train + lam)).sum(axis=(-2, -1))
