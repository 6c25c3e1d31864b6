"""The object's Gaussian model G_O, refined SplaTAM-style in the object frame O.

Isotropic Gaussians. At the first detection, one per valid masked pixel (centre at its
back-projected point, scale depth / focal, opacity 0.5, the pixel's colour). At each later
registered frame (supplementary C of the paper):

1. densify: render the model from the frame's pose; a mask pixel counts as covered when the
   silhouette there is at least 0.5 and the rendered depth is not behind the observed one by
   more than tau_d; each uncovered pixel gets a new Gaussian;
2. choose keyframes: the stored keyframes whose points, reprojected into this frame, land on
   its mask at the observed depth (share eta >= 0.5; the best ``max_keyframes``);
3. optimise, for ``iterations`` steps, each on one view drawn from the chosen keyframes and the
   current frame: L = w_d L1(depth) + w_c (0.8 L1(rgb) + 0.2 (1 - SSIM)) + w_a L1(silhouette),
   against the masked image (outside the mask the model should render nothing), with Adam at
   SplaTAM's learning rates; the views are rendered cropped to the mask's box;
4. prune Gaussians that turned transparent or grew too large;
5. add the frame's Fisher information to H_train (rows follow added and pruned Gaussians).

No I/O; the camera poses come from registration.
"""

from __future__ import annotations

import dataclasses

import numpy as np

import render
from render import Camera, Gaussians

from .config import Count, NonNegative, NonNegativeInt, Positive, PositiveShare, Share, checked
from .keyframes import Keyframe
from .ssim import ssim

BLOCKS = ("means", "log_scales", "opacity_logits", "rgb")  # optimised; quaternions stay identity (isotropic)


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class GaussianModelConfig:
    """SplaTAM's mapping, for one object."""

    iterations: NonNegativeInt = 10  # optimisation steps per registered frame (SplaTAM: 30-60 on a GPU)
    max_keyframes: NonNegativeInt = 20  # keyframes optimised with the current frame
    min_overlap: PositiveShare = 0.5  # eta: share of a keyframe's points seen again in this frame
    overlap_samples: Count = 1500  # keyframe points reprojected to measure eta
    tau_d: Positive = 0.02  # depth consistency for coverage and overlap, metres
    silhouette_covered: Share = 0.5  # a pixel is covered when the silhouette is at least this
    densify_stride: Count = 1  # new Gaussians at every this-th pixel per axis (first frame and uncovered
    # pixels alike), each as wide as the stride: 1 is SplaTAM's one Gaussian per pixel
    lr_means: NonNegative = 1e-4  # Adam's learning rates: the Gaussians' centres
    lr_rgb: NonNegative = 2.5e-3  # their colours
    lr_opacity: NonNegative = 0.05  # their opacity logits
    lr_scales: NonNegative = 1e-3  # their log scales
    w_depth: NonNegative = 1.0  # the loss's weights: depth L1
    w_color: NonNegative = 0.5  # colour (L1 and SSIM)
    w_silhouette: NonNegative = 0.5  # silhouette against the mask
    prune_opacity: Share = 0.005  # sigmoid(logit) below this is pruned
    prune_scale: Positive = 0.05  # a scale above this is pruned, metres
    crop_pad: NonNegativeInt = 8  # pixels around the mask's box rendered in each view
    fisher: bool = True  # keep H_train
    seed: NonNegativeInt = 0  # the model's random stream


@dataclasses.dataclass(kw_only=True)
class ModelUpdate:
    """What one update did."""

    added: int
    pruned: int
    keyframes_used: int
    loss_first: float  # of the first and last iteration
    loss_last: float
    times_ms: dict  # densify, select, optimise, prune, fisher


def crop_box(mask: np.ndarray, pad: int) -> tuple[int, int, int, int] | None:
    """(x0, y0, x1, y1), end exclusive, of the mask's bounding box grown by ``pad``; None if empty."""
    rows, cols = np.nonzero(mask)
    if not len(rows):
        return None
    H, W = mask.shape
    return (max(int(cols.min()) - pad, 0), max(int(rows.min()) - pad, 0), min(int(cols.max()) + pad + 1, W),
            min(int(rows.max()) + pad + 1, H))


def view_camera(K: np.ndarray, T_obj_cam: np.ndarray, box: tuple[int, int, int, int]) -> Camera:
    """The camera of a view in O, cropped to ``box`` (the principal point moves with the crop)."""
    x0, y0, x1, y1 = box
    Kc = np.array(K, np.float64)
    Kc[0, 2] -= x0
    Kc[1, 2] -= y0
    return Camera(K=Kc, T_cam_world=np.linalg.inv(T_obj_cam), width=x1 - x0, height=y1 - y0)


class _Adam:
    def __init__(self, lrs: dict[str, float]):
        self.lrs = lrs
        self.m: dict[str, np.ndarray] = {}
        self.v: dict[str, np.ndarray] = {}
        self.t = 0

    def step(self, params: dict[str, np.ndarray], grads: dict[str, np.ndarray], b1=0.9, b2=0.999, eps=1e-15):
        self.t += 1
        c1, c2 = 1 - b1**self.t, 1 - b2**self.t
        for k, g in grads.items():
            m = self.m.setdefault(k, np.zeros_like(g))
            v = self.v.setdefault(k, np.zeros_like(g))
            m *= b1
            m += (1 - b1) * g
            v *= b2
            v += (1 - b2) * g * g
            params[k] -= (self.lrs[k] * (m / c1) / (np.sqrt(v / c2) + eps)).astype(np.float32)

    def keep(self, rows: np.ndarray, n_new: int = 0) -> None:
        """Follow the Gaussians: keep ``rows``, then append ``n_new`` fresh ones."""
        for d in (self.m, self.v):
            for k, a in d.items():
                a = a[rows]
                d[k] = np.concatenate([a, np.zeros((n_new,) + a.shape[1:], a.dtype)]) if n_new else a


class GaussianModel:
    """G_O and its Fisher state H_train."""

    def __init__(self, cfg: GaussianModelConfig = GaussianModelConfig()):
        self.cfg = cfg
        self.p: dict[str, np.ndarray] = {"means": np.zeros((0, 3), np.float32),
                                         "log_scales": np.zeros((0, 1), np.float32),
                                         "opacity_logits": np.zeros(0, np.float32), "rgb": np.zeros((0, 3), np.float32)}
        self.H_train = np.zeros((0, 12), np.float32)  # [N, 12] Gaussians.flat's layout (isotropic)
        self.adam = _Adam({"means": cfg.lr_means, "log_scales": cfg.lr_scales, "opacity_logits": cfg.lr_opacity,
                           "rgb": cfg.lr_rgb})
        self.rng = np.random.default_rng(cfg.seed)

    def __len__(self) -> int:
        return len(self.p["means"])

    def gaussians(self) -> Gaussians:
        n = len(self)
        quats = np.zeros((n, 4), np.float32)
        quats[:, 0] = 1
        return Gaussians(
            means=self.p["means"],
            quats=quats,
            log_scales=self.p["log_scales"],
            opacity_logits=self.p["opacity_logits"],
            rgb=np.clip(self.p["rgb"], 0.0, 1.0),
        )

    # -- the steps

    def initialise(self, kf: Keyframe) -> int:
        """One Gaussian per valid masked pixel of the first frame (per stride block)."""
        return self._add(kf, self._on_stride(kf.uv))

    def update(self, current: Keyframe, keyframes: list[Keyframe]) -> ModelUpdate:
        """Densify from ``current``, optimise on it and the overlapping ``keyframes``, prune,
        accumulate Fisher information."""
        import time

        times = {}
        t = time.perf_counter()
        added = self._densify(current) if len(self) else self.initialise(current)
        times["densify"] = 1e3 * (time.perf_counter() - t)
        t = time.perf_counter()
        chosen = self.select_keyframes(current, keyframes)
        times["select"] = 1e3 * (time.perf_counter() - t)
        t = time.perf_counter()
        views = [current] + chosen
        losses = [self._iterate(views[int(self.rng.integers(len(views)))]) for _ in range(self.cfg.iterations)]
        times["optimise"] = 1e3 * (time.perf_counter() - t)
        t = time.perf_counter()
        pruned = self._prune()
        times["prune"] = 1e3 * (time.perf_counter() - t)
        t = time.perf_counter()
        if self.cfg.fisher and len(self):
            box = crop_box(current.mask, self.cfg.crop_pad)
            x0, y0, x1, y1 = box
            cam = view_camera(current.K, current.T_obj_cam, box)
            self.H_train += render.fisher(self.gaussians(), cam, current.mask[y0:y1, x0:x1])
        times["fisher"] = 1e3 * (time.perf_counter() - t)
        return ModelUpdate(
            added=added,
            pruned=pruned,
            keyframes_used=len(chosen),
            loss_first=losses[0] if losses else np.nan,
            loss_last=losses[-1] if losses else np.nan,
            times_ms=times,
        )

    def select_keyframes(self, current: Keyframe, keyframes: list[Keyframe]) -> list[Keyframe]:
        """The keyframes (other than ``current``) with overlap eta >= min_overlap, best first."""
        scored = []
        T_cam_obj = np.linalg.inv(current.T_obj_cam)
        H, W = current.mask.shape
        for kf in keyframes:
            if kf.step == current.step or not len(kf.points_obj):
                continue
            stride = max(1, len(kf.points_obj) // self.cfg.overlap_samples)
            p = kf.points_obj[::stride] @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
            z = p[:, 2]
            front = z > 1e-3
            u = np.round(current.K[0, 0] * p[front, 0] / z[front] + current.K[0, 2]).astype(np.int64)
            v = np.round(current.K[1, 1] * p[front, 1] / z[front] + current.K[1, 2]).astype(np.int64)
            inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
            u, v, zf = u[inside], v[inside], z[front][inside]
            seen = current.mask[v, u] & (np.abs(current.depth[v, u] - zf) <= self.cfg.tau_d)
            eta = float(seen.sum()) / len(p)
            if eta >= self.cfg.min_overlap:
                scored.append((eta, kf.step, kf))
        scored.sort(key=lambda s: (-s[0], -s[1]))
        return [kf for _, _, kf in scored[:self.cfg.max_keyframes]]

    def render_view(self, K: np.ndarray, T_obj_cam: np.ndarray, width: int, height: int) -> render.RenderResult:
        """The model seen from a camera in O, full size."""
        return render.render(
            self.gaussians(), Camera(K=K, T_cam_world=np.linalg.inv(T_obj_cam), width=width, height=height)
        )

    # -- internals

    def _add(self, kf: Keyframe, which: np.ndarray) -> int:
        uv = kf.uv[which]
        if not len(uv):
            return 0
        z = kf.depth[uv[:, 1], uv[:, 0]].astype(np.float64)
        focal = 0.5 * (kf.K[0, 0] + kf.K[1, 1])
        new = {"means": kf.points_obj[which].astype(np.float32),
               "log_scales": np.log(self.cfg.densify_stride * z / focal).astype(np.float32)[:, None],
               "opacity_logits": np.zeros(len(uv), np.float32), "rgb": kf.colors[which].astype(np.float32)}
        for k in self.p:
            self.p[k] = np.concatenate([self.p[k], new[k]])
        self.adam.keep(np.arange(len(self) - len(uv)), len(uv))
        self.H_train = np.concatenate([self.H_train, np.zeros((len(uv), self.H_train.shape[1]), np.float32)])
        return len(uv)

    def _densify(self, kf: Keyframe) -> int:
        r = self.render_view(kf.K, kf.T_obj_cam, kf.width, kf.height)
        u, v = kf.uv[:, 0], kf.uv[:, 1]
        a = r.alpha[v, u]
        z_r = r.depth[v, u] / np.maximum(a, 1e-6)
        # uncovered: no silhouette, or the model's surface lies behind the observed one (a new surface
        # in front). One-sided, as SplaTAM's test: a render in front of the observation, which blending
        # across a grazing surface gives, is no reason to add Gaussians behind it.
        covered = (a >= self.cfg.silhouette_covered) & (z_r - kf.depth[v, u] <= self.cfg.tau_d)
        return self._add(kf, ~covered & self._on_stride(kf.uv))

    def _on_stride(self, uv: np.ndarray) -> np.ndarray:
        s = self.cfg.densify_stride
        return (uv[:, 0] % s == 0) & (uv[:, 1] % s == 0) if s > 1 else np.ones(len(uv), bool)

    def _iterate(self, kf: Keyframe) -> float:
        cfg = self.cfg
        box = crop_box(kf.mask, cfg.crop_pad)
        x0, y0, x1, y1 = box
        cam = view_camera(kf.K, kf.T_obj_cam, box)
        m = kf.mask[y0:y1, x0:x1].astype(np.float32)
        d_obs = kf.depth[y0:y1, x0:x1]
        rgb_t = kf.rgb[y0:y1, x0:x1].astype(np.float32) / 255.0 * m[..., None]
        depth_t = d_obs * m
        depth_w = ((d_obs > 0) | (m == 0)).astype(np.float32)  # no depth loss on mask pixels without depth
        g = self.gaussians()
        out = render.render(g, cam)
        n = m.size
        dr = out.rgb - rgb_t
        dd = (out.depth - depth_t) * depth_w
        da = out.alpha - m
        s, ds = ssim(out.rgb, rgb_t, grad=True)
        loss = (cfg.w_depth * np.abs(dd).sum() / n + cfg.w_color * (0.8 * np.abs(dr).sum() / (3 * n) + 0.2 * (1 - s))
                + cfg.w_silhouette * np.abs(da).sum() / n)
        d_rgb = cfg.w_color * (0.8 * np.sign(dr) / (3 * n) - 0.2 * ds)
        d_depth = cfg.w_depth * np.sign(dd) * depth_w / n
        d_alpha = cfg.w_silhouette * np.sign(da) / n
        gr = render.render_backward(g, cam, d_rgb.astype(np.float32), d_depth.astype(np.float32),
                                    d_alpha.astype(np.float32), forward=out)
        grads = {"means": gr.means, "log_scales": gr.log_scales, "opacity_logits": gr.opacity_logits, "rgb": gr.rgb}
        self.adam.step(self.p, grads)
        return float(loss)

    def _prune(self) -> int:
        op = 1 / (1 + np.exp(-self.p["opacity_logits"]))
        keep = (op >= self.cfg.prune_opacity) & (np.exp(self.p["log_scales"][:, 0]) <= self.cfg.prune_scale)
        if keep.all():
            return 0
        rows = np.flatnonzero(keep)
        for k in self.p:
            self.p[k] = self.p[k][rows]
        self.adam.keep(rows)
        self.H_train = self.H_train[rows]
        return int(len(keep) - len(rows))
