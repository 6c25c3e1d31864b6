"""Re-acquiring a lost track: pose hypotheses on the floor, refined, verified by free space.

After a gap the coasted prediction can be anywhere; the detection says where the object is and
the prior says how it stands (upright: every benchmark motion turns it about the vertical
only). So the hypotheses are floor poses: a full ring of yaws about the vertical, each with P's
centroid over the detection's back-projected centre and shifted on a grid around it (a partial
view's centre lies nearer the camera than the object's), plus the coasted guess itself. Each is
scored by the share of the frame's points that land on P (a distance grid, so thousands cost
milliseconds); the best distinct few are refined by point-to-plane ICP on P's expected overlap,
and each refined pose is judged by the one test that does not need the frame to overlap P:

**Free space** (after Papazov and Burschka's hypothesis test, DART's free-space term and BOP's
VSD). P placed at the pose is projected into the frame: a point of P that lands more than
``margin`` in front of what the camera saw at every pixel near it (the object's surface, or the
room behind it) sits in space the camera saw empty, a violation; one within ``margin`` of the
object's own depth is evidence; one behind what the camera saw is hidden, untestable. A pose with
enough testable points and few violations is consistent even when most of the frame is surface
P has never seen; the truth cannot put P in front of what the camera saw.

One decision, one refusal code per test, checked in this order: ``unverifiable`` (too few of P's
points testable), ``free_space`` (too many violations), ``rmse`` (the overlap's point-to-plane
fit), ``ambiguous`` (another distinct pose passes as well).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated

import numpy as np
from scipy import ndimage

from ..config import Angle, Count, Domain, NonNegative, NonNegativeInt, Positive, PositiveShare, checked
from ..geometry import pose_error


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class HypothesesConfig:
    """Where a lost track's hypotheses come from and how many are refined."""

    upright: bool = True  # the prior: the object turns about the vertical only (every benchmark motion);
    # False keeps only the coasted guess and the coarse stage
    yaw_step_deg: Annotated[float, Domain(0.0, 360.0, low_open=True)] = 30.0  # the ring of yaws about the vertical
    shift_step: Positive = 0.03  # the translation grid around the detection's centre, m
    shift_span: NonNegative = 1.0  # the grid spans this share of P's horizontal radius each way
    score_points: Annotated[int, Domain(10)] = 400  # frame points scored per hypothesis
    free_space_points: NonNegativeInt = 300  # P's points whose free-space test scores each hypothesis too (0: none)
    inlier_m: Positive = 0.015  # a frame point within this of P counts for a hypothesis
    refine: Count = 5  # best distinct hypotheses refined by ICP (the coasted guess besides)
    distinct_deg: Angle = 30.0  # two poses are distinct when this far apart in yaw
    distinct_m: Positive = 0.05  # or this far apart in translation


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class VerificationConfig:
    """The free-space test of a pose against the whole depth image."""

    margin: Positive = 0.02  # m: in front of what the camera saw by more than this is a violation, within it evidence
    border_px: NonNegativeInt = 2  # a point must be in front of every pixel this near (a silhouette's pixel of
    # error is not free)
    points: Annotated[int, Domain(10)] = 3000  # P's points tested (an even subsample)
    min_testable: Count = 30  # fewer testable points: unverifiable
    max_violations: Annotated[float, Domain(0.0, 1.0, high_open=True)] = 0.1  # share of the testable points
    violation_weight: NonNegative = 5.0  # a pose's score: evidence minus this many per violation
    ambiguity: PositiveShare = 0.8  # another distinct pose that passes with more than this share of the best's score
    past_views: NonNegativeInt = 8  # the reverse test: the frame's points against this many earlier accepted views
    # (keyframes, evenly spaced; 0: off)
    frame_points: Annotated[int, Domain(10)] = 500  # the frame's points the reverse test places


@dataclasses.dataclass(frozen=True, kw_only=True)
class FrameView:
    """The whole frame the free-space test reads: depth [H, W] (m; 0 or NaN: no reading) and K."""

    depth: np.ndarray
    K: np.ndarray


@dataclasses.dataclass(frozen=True, kw_only=True)
class Verdict:
    """The free-space test of one pose."""

    evidence: int  # P's points on the object's seen surface
    violations: int  # P's points in space the camera saw empty
    hidden: int  # behind what the camera saw, or outside the image
    seen_testable: int = 0  # the reverse test: the frame's points some earlier view covered
    seen_through: int = 0  # and those an earlier view saw through (in front of what it saw)

    @property
    def testable(self) -> int:
        return self.evidence + self.violations + self.seen_testable

    @property
    def violation_share(self) -> float:
        return (self.violations + self.seen_through) / self.testable if self.testable else 1.0

    def score(self, cfg: VerificationConfig) -> float:
        return self.evidence - cfg.violation_weight * (self.violations + self.seen_through)


def free_space(P_obj: np.ndarray, T_obj_cam: np.ndarray, view: FrameView, d_near: np.ndarray, mask: np.ndarray,
               cfg: VerificationConfig) -> Verdict:
    """The free-space test of P's points [N, 3] (in O) at the camera pose ``T_obj_cam``.

    ``d_near``: ``smallest_depth`` (a violation must hold against every pixel near the point, so
    against the nearest one); ``mask``: the object's pixels (evidence only there)."""
    R, t = T_obj_cam[:3, :3], T_obj_cam[:3, 3]
    p = (P_obj - t) @ R  # into the camera: R^T (p - t)
    K = view.K
    h, w = d_near.shape
    z = p[:, 2]
    front = z > 1e-3
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.floor(K[0, 0] * p[:, 0] / z + K[0, 2]).astype(np.int64, copy=False)
        v = np.floor(K[1, 1] * p[:, 1] / z + K[1, 2]).astype(np.int64, copy=False)
    inside = front & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    u, v, z = u[inside], v[inside], z[inside]
    near = d_near[v, u]
    read = near > 0  # every pixel around has a reading
    violation = read & (z < near - cfg.margin)
    evidence = mask[v, u] & (np.abs(z - np.nan_to_num(view.depth[v, u], nan=-1.0)) <= cfg.margin)
    evidence &= ~violation
    n_v, n_e = int(violation.sum()), int(evidence.sum())
    return Verdict(evidence=n_e, violations=n_v, hidden=len(P_obj) - n_v - n_e)


@dataclasses.dataclass(frozen=True, kw_only=True)
class PastView:
    """An earlier accepted view for the reverse test: its camera in O and ``smallest_depth``."""

    T_obj_cam: np.ndarray
    K: np.ndarray
    d_near: np.ndarray


def seen_through(points_obj: np.ndarray, past: list[PastView], margin: float) -> tuple[int, int]:
    """(covered, seen through) of the frame's points placed in O [N, 3]: a point is covered when
    some earlier view has a reading around its pixel, and seen through when it lies more than
    ``margin`` in front of what some earlier view saw there (the rigid object would have hidden
    that, so the point was not there)."""
    covered = np.zeros(len(points_obj), bool)
    through = np.zeros(len(points_obj), bool)
    for pv in past:
        p = (points_obj - pv.T_obj_cam[:3, 3]) @ pv.T_obj_cam[:3, :3]
        h, w = pv.d_near.shape
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = np.floor(pv.K[0, 0] * p[:, 0] / z + pv.K[0, 2])
            v = np.floor(pv.K[1, 1] * p[:, 1] / z + pv.K[1, 2])
        inside = (z > 1e-3) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
        ui, vi = np.where(inside, u, 0).astype(np.int64), np.where(inside, v, 0).astype(np.int64)
        near = pv.d_near[vi, ui]
        read = inside & (near > 0)
        covered |= read
        through |= read & (z < near - margin)
    return int(covered.sum()), int(through.sum())


def smallest_depth(view: FrameView, border_px: int) -> np.ndarray:
    """[H, W] the smallest depth within ``border_px`` of each pixel, 0 where any has no reading."""
    d = np.nan_to_num(np.asarray(view.depth, np.float64), nan=0.0)
    if not border_px:
        return d
    low = ndimage.minimum_filter(np.where(d > 0, d, np.inf), size=2 * border_px + 1)
    holes = ndimage.maximum_filter((d <= 0).astype(np.uint8), size=2 * border_px + 1) > 0
    return np.where(holes | ~np.isfinite(low), 0.0, low)


class DistanceGrid:
    """Distance to P's nearest point on a voxel grid around P, looked up in O(1) per point."""

    def __init__(self, P_obj: np.ndarray, voxel: float = 0.005, pad: float = 0.05, max_cells: int = 2_000_000):
        self.lo = P_obj.min(0) - pad
        extent = P_obj.max(0) + pad - self.lo
        # a P spread wide (a copy merged far off) gets coarser voxels, not a grid that fills the memory
        voxel = max(voxel, float(np.prod(extent) / max_cells) ** (1 / 3))
        self.voxel = voxel
        shape = np.ceil(extent / voxel).astype(int) + 1
        occ = np.ones(shape, bool)
        ijk = np.floor((P_obj - self.lo) / voxel).astype(int)
        occ[ijk[:, 0], ijk[:, 1], ijk[:, 2]] = False
        self.d = ndimage.distance_transform_edt(occ) * voxel

    def __call__(self, p: np.ndarray) -> np.ndarray:
        """Distances of points [..., 3] in O to P (inf outside the grid)."""
        ijk = np.floor((p - self.lo) / self.voxel).astype(np.int64)
        shape = np.array(self.d.shape)
        ok = np.all((ijk >= 0) & (ijk < shape), -1)
        out = np.full(p.shape[:-1], np.inf)
        out[ok] = self.d[ijk[ok][:, 0], ijk[ok][:, 1], ijk[ok][:, 2]]
        return out


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def free_space_many(P_world: np.ndarray, T_world_cam: np.ndarray, view: FrameView, d_near: np.ndarray,
                    mask: np.ndarray, margin: float) -> tuple[np.ndarray, np.ndarray]:
    """(evidence [H], violations [H]) of the free-space test for P's points placed
    in the world by H hypotheses, ``P_world`` [H, M, 3]: ``free_space`` for many poses at once."""
    p = (P_world - T_world_cam[:3, 3]) @ T_world_cam[:3, :3]
    K = view.K
    h, w = d_near.shape
    z = p[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.floor(K[0, 0] * p[..., 0] / z + K[0, 2])
        v = np.floor(K[1, 1] * p[..., 1] / z + K[1, 2])
    inside = (z > 1e-3) & (u >= 0) & (u < w) & (v >= 0) & (v < h)
    ui, vi = np.where(inside, u, 0).astype(np.int64), np.where(inside, v, 0).astype(np.int64)
    near = d_near[vi, ui]
    violation = inside & (near > 0) & (z < near - margin)
    depth = np.nan_to_num(np.asarray(view.depth, np.float64), nan=-1.0)[vi, ui]
    evidence = inside & mask[vi, ui] & (np.abs(z - depth) <= margin) & ~violation
    return evidence.sum(-1), violation.sum(-1)


def floor_hypotheses(seen_world: np.ndarray, guess: np.ndarray, P_obj: np.ndarray, grid: DistanceGrid,
                     cfg: HypothesesConfig, judge=None) -> list[tuple[float, np.ndarray]]:
    """(score, T_world_obj) of the floor poses: each yaw of the ring times R_guess, P's centre over
    the seen points' centre shifted on the grid, the guess's height; best first. The score is the
    share of the frame's points on P, plus, with ``judge`` = (P_sub [M, 3], T_world_cam, view,
    d_near, mask, VerificationConfig), the free-space test's (evidence - weight x violations) / M
    of P's points at the pose: a view of mostly new surface has few points on P, but P at the
    wrong pose sits in space the camera saw empty."""
    rng = np.random.default_rng(0)  # a fixed subsample: the same frame gives the same hypotheses
    pts = seen_world if len(seen_world) <= cfg.score_points else \
        seen_world[np.sort(rng.choice(len(seen_world), cfg.score_points, replace=False))]
    c_obj = P_obj.mean(0)
    radius = float(np.hypot(*(P_obj[:, :2] - c_obj[:2]).T).max()) if len(P_obj) else 0.0
    n = int(cfg.shift_span * radius / cfg.shift_step)
    g = np.arange(-n, n + 1) * cfg.shift_step
    shifts = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    centre = seen_world[:, :2].mean(0)
    out = []
    for yaw in np.radians(np.arange(0.0, 360.0, cfg.yaw_step_deg)):
        R = rot_z(yaw) @ guess[:3, :3]
        t0 = np.array([*(centre - (R @ c_obj)[:2]), guess[2, 3]])
        t = np.concatenate([t0[None, :2] + shifts, np.full((len(shifts), 1), t0[2])], 1)  # [S, 3]
        p_obj = (pts[None] - t[:, None]) @ R  # R^T (w - t), [S, N, 3]
        score = np.mean(grid(p_obj) < cfg.inlier_m, 1)
        if judge is not None:
            P_sub, T_world_cam, view, d_near, mask, vc = judge
            e, v = free_space_many(P_sub @ R.T + t[:, None], T_world_cam, view, d_near, mask, vc.margin)
            score = score + (e - vc.violation_weight * v) / len(P_sub)
        for i in range(len(shifts)):
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, t[i]
            out.append((float(score[i]), T))
    out.sort(key=lambda x: -x[0])
    return out


def distinct(a: np.ndarray, b: np.ndarray, cfg: HypothesesConfig) -> bool:
    """Two poses of O in the world are distinct hypotheses (apart in yaw or in translation)."""
    deg, mm = pose_error(a, b)
    return deg > cfg.distinct_deg or mm > 1e3 * cfg.distinct_m


def even(a: np.ndarray, n: int) -> np.ndarray:
    """At most ``n`` rows of ``a``, evenly spaced (all of them when it has fewer)."""
    return a[np.linspace(0, len(a) - 1, min(len(a), n)).astype(int)] if len(a) else a


def best_distinct(scored: list[tuple[float, np.ndarray]], k: int, cfg: HypothesesConfig) -> list[np.ndarray]:
    """The ``k`` best of ``scored`` (best first) that are pairwise distinct."""
    kept: list[np.ndarray] = []
    for _, T in scored:
        if all(distinct(T, U, cfg) for U in kept):
            kept.append(T)
            if len(kept) == k:
                break
    return kept
