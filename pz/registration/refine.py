"""The refinement stage: coarse-to-fine ICP (point-to-plane or Colored) from one starting pose."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from .clouds import Pyramid, crop_near, o3d
from .config import RegistrationConfig
from .records import RegistrationTimes


@dataclasses.dataclass(frozen=True, kw_only=True)
class PlaneFit:
    """The point-to-plane residuals of an alignment and how well they pin each direction."""

    rmse: float  # RMS of (T p - q) . n_q, m
    weakest: float  # smallest eigenvalue of the per-point information, rotations in units of the cloud's radius
    info: np.ndarray | None = None  # [6, 6] the information per point (rotation times the radius, translation)
    centre: np.ndarray | None = None  # [3] the correspondences' centroid in O, which the rotation turns about
    radius: float = 1.0  # their RMS distance from it, m

    @property
    def directions(self) -> np.ndarray:
        """[6, 6] the information's unit eigenvectors (columns), weakest first; only the slide test
        reads them, so a tracked frame does not pay for them."""
        return np.linalg.eigh(self.info)[1]


def _residuals(src, tgt, T: np.ndarray, corr: np.ndarray):
    """(points of ``src`` at ``T``, their residuals (T p - q) . n_q, the normals n_q) of ``corr``."""
    p = np.asarray(src.points)[corr[:, 0]] @ T[:3, :3].T + T[:3, 3]
    n = np.asarray(tgt.normals)[corr[:, 1]]
    return p, np.einsum("ij,ij->i", p - np.asarray(tgt.points)[corr[:, 1]], n), n


def plane_rmse(src, tgt, T: np.ndarray, corr: np.ndarray) -> float:
    """``plane_fit``'s RMSE alone (inf with fewer than 6 correspondences), without its information."""
    return float(np.sqrt(np.mean(_residuals(src, tgt, T, corr)[1] ** 2))) if len(corr) >= 6 else float("inf")


def plane_fit(src, tgt, T: np.ndarray, corr: np.ndarray) -> PlaneFit:
    """The fit of correspondences ``corr`` [K, 2] (source index, target index) at pose ``T``."""
    if len(corr) < 6:
        return PlaneFit(rmse=float("inf"), weakest=0.0)
    p, r, n = _residuals(src, tgt, T, corr)
    rmse = float(np.sqrt(np.mean(r ** 2)))
    # degeneracy: the same information about the points' centroid, rotations scaled by their radius
    Jc, c, radius = centred_jacobian(p, n)
    info = Jc.T @ Jc / len(p)
    return PlaneFit(rmse=rmse, weakest=float(np.linalg.eigvalsh(info)[0]), info=info, centre=c, radius=radius)


def slid(fit: PlaneFit, T: np.ndarray, step: float, k: int = 0, directions: np.ndarray | None = None) -> np.ndarray:
    """``T`` moved ``step`` m along the fit's ``k``-th direction (0: the weakest; ``directions``:
    ``fit.directions`` computed once by a caller that slides often): the correspondences turn
    about their centroid and shift so that they move by about ``step``, the twist ``plane_fit``
    measures information in."""
    from scipy.spatial.transform import Rotation

    d = step * (fit.directions if directions is None else directions)[:, k]
    M = np.eye(4)
    M[:3, :3] = Rotation.from_rotvec(d[:3] / fit.radius).as_matrix()
    M[:3, 3] = fit.centre - M[:3, :3] @ fit.centre + d[3:]
    return M @ T


def centred_jacobian(p: np.ndarray, n: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(J [K, 6], centroid c, radius) of the point-to-plane residuals of points ``p`` on normals
    ``n`` for a twist about the points' centroid, its rotation part times their RMS radius: the
    coordinates ``weakest`` is measured in."""
    c, radius = _centroid_radius(p)
    return np.hstack([np.cross(p - c, n) / radius, n]), c, radius


def _centroid_radius(p: np.ndarray) -> tuple[np.ndarray, float]:
    c = p.mean(0)
    return c, float(np.sqrt(np.mean(np.sum((p - c) ** 2, 1)))) or 1.0


@dataclasses.dataclass(frozen=True, kw_only=True)
class Alignment:
    """Where ICP from one start ended: the pose and its last stage's correspondences."""

    T: np.ndarray | None  # [4, 4] camera -> O (None: ICP failed, see ``error``)
    source: object = None  # the frame's finest level (Open3D cloud, camera frame)
    target: object = None  # P's finest level as the last stage saw it (cropped for Colored ICP)
    corr: np.ndarray | None = None  # [K, 2] (source index, target index) within the last stage's distance
    open3d_fitness: float = 0.0  # the share of the source's points with a correspondence
    distance: float = 0.0  # the last stage's correspondence distance, m
    colored: bool = False
    error: str = ""


def icp(src: Pyramid, target: Pyramid, init: np.ndarray, dists: list[float], cfg: RegistrationConfig,
        times: RegistrationTimes, colored: bool, overlap=None, whole_first: bool = False) -> Alignment:
    """ICP from ``init`` over the stages. ``overlap(points_cam, T, distance)``, if given, selects
    the frame points P is expected to explain at the current pose, and each stage aligns only
    those (the whole level where they are too few); ``whole_first`` runs the first stage on the
    whole frame before that. The correspondences returned are those of the whole finest level at
    the final pose."""
    reg = o3d().pipelines.registration
    t0 = time.perf_counter()
    T = init
    crit = reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=cfg.refine.iterations)
    n = len(dists)
    # new surface has nothing in P to align to and only pulls at P's edges; but from a guess far
    # off, the overlap computed there is the wrong part of the frame (docs/registration.md#acceptance)
    passes = [(i, False) for i in range(n)] if overlap is None else [(i, True) for i in range(n)]
    if overlap is not None and whole_first:
        passes.insert(0, (0, False))
    try:
        for i, restrict in passes:
            dist, s, t = dists[i], src.levels[i], target.levels[i]
            # Tukey's kernel: points of a side seen for the first time find the edge of an old one
            # within reach and would drag the frame across; robust weights let them go. Colored ICP
            # needs it even more: without it, one Gauss-Newton step on a textured plane can throw
            # the frame a metre away (docs/registration.md)
            kernel = reg.TukeyLoss(k=cfg.refine.tukey_gain * dist)
            if restrict:
                keep = np.flatnonzero(overlap(np.asarray(s.points), T, dist))
                if len(keep) >= cfg.accept.min_overlap_points:
                    s = s.select_by_index(keep)
            if colored and i >= n - cfg.refine.colored_stages:
                if cfg.refine.colored_crop:  # Open3D fits P's colour gradients afresh on every call
                    t = crop_near(t, np.asarray(s.points) @ T[:3, :3].T + T[:3, 3], 3.0 * dist)
                    if not len(t.points):
                        raise RuntimeError("no point of P within reach of the frame")
                r = reg.registration_colored_icp(
                    s, t, dist, T, reg.TransformationEstimationForColoredICP(cfg.refine.colored_lambda, kernel), crit)
            else:
                r = reg.registration_icp(s, t, dist, T, reg.TransformationEstimationPointToPlane(kernel), crit)
            T = np.asarray(r.transformation).copy()
    except RuntimeError as err:  # Colored ICP: "No correspondences found" when the guess is too far off
        times.fine_ms += 1e3 * (time.perf_counter() - t0)
        return Alignment(T=None, colored=colored, error=f"refinement failed: {err}")
    if overlap is not None and np.isfinite(T).all():
        s = src.levels[-1]
        r = reg.evaluate_registration(s, t, dist, T)
    times.fine_ms += 1e3 * (time.perf_counter() - t0)
    return Alignment(T=T, source=s, target=t, corr=np.asarray(r.correspondence_set), open3d_fitness=float(r.fitness),
                     distance=dist, colored=colored)
