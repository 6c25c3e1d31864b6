"""Registration of a frame's object points against the object's point cloud P (frame O).

Two stages, each chosen by configuration: a coarse global registration (KISS-Matcher, the
paper's choice, or Open3D's FPFH features with RANSAC) and a refinement (Open3D's Colored
ICP, the paper's choice; point-to-plane ICP; or, the default, point-to-plane with Colored ICP
where the shape leaves a direction weakly pinned), run coarse-to-fine over a few correspondence
distances with Tukey's kernel. The estimator's prediction gives the initial guess when there is
one. A result passes only if the refinement's fitness and point-to-plane RMSE say the frame lies
on the model, and a coarse result must lie within a bound of the guess (a global matcher readily
returns a box turned by 90 degrees); otherwise there is no measurement (the estimator then only
predicts), never a wrong one. An alignment that leaves a direction free (a plane, or a sliver of
one, can slide on itself) is refused too, and one that fits far worse than the recent frames did
is checked against the poses a search finds near the guess. Open3D runs on one thread here, so
that the same frames give the same bits.

Open3D and KISS-Matcher objects stay inside this module; callers see NumPy arrays.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import logging
import time

import numpy as np

from .cloud import CellSet
from .config import ConfigError

log = logging.getLogger(__name__)

COARSE = ("kiss_matcher", "fpfh")
COARSE_WHEN = ("always", "fallback")
FINE = ("colored_icp", "point_to_plane", "point_to_plane+colored_icp")


@dataclasses.dataclass(frozen=True, kw_only=True)
class RegistrationConfig:
    """Both stages of the registration and its success test."""

    coarse: str = "kiss_matcher"  # global registration: kiss_matcher or fpfh
    coarse_when: str = "fallback"  # always (every step, the paper) or fallback (no prediction, or refining it failed)
    fine: str = "point_to_plane+colored_icp"  # point_to_plane, colored_icp (the paper's) or both (docs/registration.md)
    icp_stages: tuple = ((0.02, 0.08), (0.01, 0.03), (0.005, 0.012))  # (voxel, max correspondence distance) m
    icp_iterations: int = 30  # per stage
    coarse_voxel: float = 0.01  # voxel of the clouds given to the coarse stage, m
    fpfh_radius: float = 0.05  # FPFH feature radius, m
    kiss_normal_r_gain: float = 2.0  # KISS-Matcher's normal radius in voxels
    kiss_fpfh_r_gain: float = 5.0  # and its feature radius
    min_coarse_inliers: int = 12  # KISS-Matcher's final inliers (or RANSAC's correspondences) to trust it
    min_fitness: float = 0.5  # share of the frame's points within the last stage's distance of P
    max_rmse: float = 0.005  # their RMS point-to-plane distance, m
    recheck_gain: float = 4.0  # a result with an RMSE above this many times the median of the last recheck_window
    recheck_floor: float = 0.001  #   accepted ones (and above recheck_floor, m) is suspect: the search looks for a
    recheck_window: int = (
        30  #   better-fitting pose near the guess, and the best one is kept (docs/registration.md); 0 = off
    )
    normal_radius_gain: float = 10.0  # the target's normals: from at most normal_knn points within this many voxels
    normal_knn: int = 20
    colored_lambda: float = 0.999  # Colored ICP's weight of the geometric term against the colour term (Open3D: 0.968)
    colored_stages: int = (
        3  # with Colored ICP: the last this many ICP stages are Colored ICP, the others point-to-plane
    )
    colored_below: float = 0.01
    colored_crop: bool = (
        True  # Colored ICP sees only P's points within 3 stage distances of the frame (same result, faster)
    )
    tukey_gain: float = 0.5  # point-to-plane ICP's Tukey kernel width, as a share of its stage's distance
    spacing_gain: float = 1.5  # each stage's distance is at least this times the frame's point spacing
    min_points: int = 100  # frame points needed after down-sampling
    min_constraint: float = 0.002  # the alignment's weakest direction per point, below which it is refused
    max_jump_deg: float = 30.0  # a coarse result farther than this from the guess is discarded
    max_jump_m: float = 0.25
    strict_fitness: float = 0.8  # a pose found without the guess (coarse stage, search) must pass these stricter
    strict_rmse: float = 0.002  #   tests: a wrong one merged into P would leave a ghost copy there for good
    strict_constraint: float = 0.02
    search: bool = (
        True  # when the guess and the coarse stage both fail: search poses near the guess (docs/registration.md)
    )
    search_yaw_deg: tuple = (-30.0, 30.0, 10.0)  # yaw about O's vertical: from, to, step
    search_step: float = 0.03  # translation grid step, m; the grid spans P's extent around the centroid offset
    search_points: int = 300  # frame points scored per pose
    search_tries: int = 3  # best distinct poses refined
    cov_inflation: float = 1.0  # the ICP covariance is multiplied by this (correlated residuals)
    threads: int = (
        1  # Open3D's threads while registering; 1 gives bit-identical results (its TBB sums are not), 0 = all
    )
    seed: int = 0  # RANSAC's random stream

    def __post_init__(self):
        if self.coarse not in COARSE:
            raise ConfigError(f"unknown coarse registration {self.coarse!r}; valid: {list(COARSE)}")
        if self.coarse_when not in COARSE_WHEN:
            raise ConfigError(f"unknown registration.coarse_when {self.coarse_when!r}; valid: {list(COARSE_WHEN)}")
        if self.fine not in FINE:
            raise ConfigError(f"unknown fine registration {self.fine!r}; valid: {list(FINE)}")
        if not self.icp_stages or any(len(s) != 2 or not 0 < s[0] <= s[1] for s in self.icp_stages):
            raise ConfigError(f"registration.icp_stages must be (voxel, distance) pairs with 0 < voxel <= distance, "
                              f"got {self.icp_stages}")
        if not 0 < self.colored_lambda <= 1 or self.colored_stages < 0 or self.colored_below < 0:
            raise ConfigError(f"registration.colored_lambda must lie in (0, 1], colored_stages and colored_below "
                              f"be >= 0, got {self.colored_lambda}, {self.colored_stages}, {self.colored_below}")
        if self.recheck_gain < 0 or self.recheck_floor < 0 or self.recheck_window < 0:
            raise ConfigError(f"registration.recheck_gain, recheck_floor and recheck_window must be >= 0, "
                              f"got {self.recheck_gain}, {self.recheck_floor}, {self.recheck_window}")
        if not 0 < self.min_fitness <= 1:
            raise ConfigError(f"registration.min_fitness must lie in (0, 1], got {self.min_fitness}")
        y0, y1, dy = self.search_yaw_deg
        if not (self.search_step > 0 and dy > 0 and y0 <= y1 and self.search_tries >= 1 and self.search_points >= 1):
            raise ConfigError("registration.search_*: the step, the yaw step, tries and points must be positive "
                              f"and the yaw range ordered, got step {self.search_step}, yaw {self.search_yaw_deg}, "
                              f"tries {self.search_tries}, points {self.search_points}")


@dataclasses.dataclass(kw_only=True)
class RegistrationTimes:
    """Milliseconds spent per stage in one call."""

    prepare_ms: float = 0.0  # down-sampling, normals, features
    coarse_ms: float = 0.0  # the coarse stage and the search
    fine_ms: float = 0.0

    @property
    def total_ms(self) -> float:
        return self.prepare_ms + self.coarse_ms + self.fine_ms


@dataclasses.dataclass(kw_only=True)
class RegistrationResult:
    """The outcome of one registration. ``T_obj_cam`` and ``covariance`` are None on failure."""

    ok: bool
    T_obj_cam: np.ndarray | None  # [4, 4] the camera in O
    covariance: np.ndarray | None  # [6, 6] of a right perturbation of T_world_obj (rotation, translation)
    fitness: float
    rmse: float  # RMS point-to-plane distance of the last stage's correspondences, m
    used_coarse: bool  # the pose came from the coarse stage or the search, not from the guess
    coarse_inliers: int
    constraint: float  # the alignment's weakest direction per point (near 0: it could slide; docs/registration.md)
    reason: str  # why it failed ("" when ok)
    times: RegistrationTimes
    rechecked: bool = False  # the result fitted far worse than the recent frames, so the search looked for a better one


def _o3d():
    import open3d as o3d

    return o3d


def _cloud(points: np.ndarray, colors: np.ndarray | None = None):
    o3d = _o3d()
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, np.float64)))
    if colors is not None:
        pc.colors = o3d.utility.Vector3dVector(np.ascontiguousarray(colors, np.float64))
    return pc


@contextlib.contextmanager
def _open3d_threads(n: int):
    """Limit Open3D's threads inside the block (a process-wide setting, restored after)."""
    o3d = _o3d()
    before = o3d.utility.get_max_threads()
    o3d.utility.set_max_threads(n)
    try:
        yield
    finally:
        o3d.utility.set_max_threads(before)


def _estimate_normals(pc, voxel: float, cfg: RegistrationConfig) -> None:
    """Normals from the nearest ``normal_knn`` points (within a generous radius), not a fixed
    radius: a far object or a small image samples sparsely."""
    o3d = _o3d()
    pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.normal_radius_gain * voxel,
                                                             max_nn=cfg.normal_knn))


class _Pyramid:
    """One cloud down-sampled at each ICP stage's voxel, with normals; FPFH features lazily."""

    def __init__(self, points: np.ndarray, colors: np.ndarray, cfg: RegistrationConfig, normals: bool):
        self.cfg = cfg
        self.full = _cloud(points, colors)
        self.levels = []
        for voxel, _ in cfg.icp_stages:
            pc = self.full.voxel_down_sample(voxel)
            if normals:
                _estimate_normals(pc, voxel, cfg)
            self.levels.append(pc)
        self._coarse = None
        self._spacing = None

    @property
    def spacing(self) -> float:
        """Median nearest-neighbour distance of the finest level, m (inf with under two points)."""
        if self._spacing is None:
            pc = self.levels[-1]
            self._spacing = (float(np.median(np.asarray(pc.compute_nearest_neighbor_distance())))
                             if len(pc.points) >= 2 else float("inf"))
        return self._spacing

    def coarse(self, voxel: float):
        """(cloud at ``voxel`` with normals, its FPFH features, radius fpfh_radius scaled like the voxel)."""
        if self._coarse is None or self._coarse[0] != voxel:
            o3d = _o3d()
            pc = self.full.voxel_down_sample(voxel)
            _estimate_normals(pc, voxel, self.cfg)
            radius = self.cfg.fpfh_radius * voxel / self.cfg.coarse_voxel
            f = o3d.pipelines.registration.compute_fpfh_feature(
                pc, o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=100))
            self._coarse = (voxel, pc, f)
        return self._coarse[1:]


@dataclasses.dataclass(kw_only=True)
class _PlaneFit:
    """The point-to-plane residuals of an alignment and how well they pin each direction."""

    rmse: float  # RMS of (T p - q) . n_q, m
    info: np.ndarray  # [6, 6] sum of J^T J, J = [p' x n, n] (left perturbation in O, rotation first)
    weakest: float  # smallest eigenvalue of the per-point information, rotations in units of the cloud's radius


def _plane_fit(src, tgt, T: np.ndarray, corr: np.ndarray) -> _PlaneFit:
    if len(corr) < 6:
        return _PlaneFit(rmse=float("inf"), info=np.zeros((6, 6)), weakest=0.0)
    p = np.asarray(src.points)[corr[:, 0]] @ T[:3, :3].T + T[:3, 3]
    q = np.asarray(tgt.points)[corr[:, 1]]
    n = np.asarray(tgt.normals)[corr[:, 1]]
    rmse = float(np.sqrt(np.mean(np.einsum("ij,ij->i", p - q, n) ** 2)))
    J = np.hstack([np.cross(p, n), n])
    # degeneracy: the same information about the points' centroid, rotations scaled by their radius
    c = p.mean(0)
    radius = float(np.sqrt(np.mean(np.sum((p - c) ** 2, 1)))) or 1.0
    Jc = np.hstack([np.cross(p - c, n) / radius, n])
    return _PlaneFit(rmse=rmse, info=J.T @ J, weakest=float(np.linalg.eigvalsh(Jc.T @ Jc / len(p))[0]))


@dataclasses.dataclass(kw_only=True)
class _Refined:
    """What the coarse-to-fine ICP from one starting pose gave."""

    ok: bool
    T: np.ndarray | None
    fitness: float
    fit: _PlaneFit | None
    reason: str

    @property
    def rmse(self) -> float:
        return self.fit.rmse if self.fit is not None else 0.0


def _crop_near(target, points: np.ndarray, reach: float):
    """The target's points within ``reach`` of one of ``points`` [N, 3]."""
    from scipy.spatial import cKDTree

    tp = np.asarray(target.points)
    near = CellSet(points, reach).contains(tp)  # a cheap superset first: the cells around the points'
    idx = np.flatnonzero(near)
    d, _ = cKDTree(points).query(tp[idx], distance_upper_bound=reach)
    return target.select_by_index(idx[np.isfinite(d)])


class Frame:
    """A frame's object points [M, 3] (camera frame) and colours [M, 3], with what registering
    it computes once whatever the guess: its down-sampled levels and its coarse result."""

    def __init__(self, points_cam: np.ndarray, colors: np.ndarray):
        self.points_cam, self.colors = points_cam, colors
        self._pyramid: _Pyramid | None = None
        self.coarse: tuple | None = None  # (the target's version, the coarse stage's (T, inliers, ok))

    def pyramid(self, cfg: RegistrationConfig) -> _Pyramid:
        if self._pyramid is None or self._pyramid.cfg is not cfg:
            self._pyramid = _Pyramid(self.points_cam, self.colors, cfg, normals=False)
            self.coarse = None
        return self._pyramid


class Registrar:
    """Registers frames against a target cloud P in O; ``set_target`` whenever P has changed."""

    def __init__(self, cfg: RegistrationConfig = RegistrationConfig()):
        self.cfg = cfg
        self._target: _Pyramid | None = None
        self._target_version = 0  # counts set_target calls: a frame's coarse result holds for one target
        self._calls = 0
        self._rmses = collections.deque(maxlen=max(cfg.recheck_window, 1))  # of the accepted frames

    def set_target(self, points: np.ndarray, colors: np.ndarray) -> None:
        """P's points [V, 3] in O and colours [V, 3] in [0, 1]."""
        with _open3d_threads(self.cfg.threads):
            self._target = _Pyramid(points, colors, self.cfg, normals=True)
        self._target_version += 1

    def frame(self, points_cam: np.ndarray, colors: np.ndarray) -> Frame:
        """A frame's points [M, 3] (camera frame) and colours, to register from one guess or
        several: its down-sampled levels and its coarse result are computed once."""
        return Frame(points_cam, colors)

    def register(self, points_cam, colors: np.ndarray | None = None, T_obj_cam_guess: np.ndarray | None = None,
                 search: bool = True) -> RegistrationResult:
        """Find T_obj_cam that puts the frame's points [M, 3] (camera frame) on P; ``points_cam``
        may be a ``Frame`` (then without ``colors``), which later calls with other guesses reuse.
        ``search=False`` skips the search near the guess (a caller that ran it already: its
        starting poses depend on the guess's rotation and height only)."""
        if self._target is None:
            raise RuntimeError("set_target() before register()")
        frame = points_cam if isinstance(points_cam, Frame) else Frame(points_cam, colors)
        with _open3d_threads(self.cfg.threads):
            return self._register(frame, T_obj_cam_guess, search)

    def _register(self, frame: Frame, T_obj_cam_guess, search: bool = True) -> RegistrationResult:
        cfg = self.cfg
        times = RegistrationTimes()
        t0 = time.perf_counter()
        src = frame.pyramid(cfg)  # both ICPs use the target's normals only
        if len(src.levels[-1].points) < cfg.min_points:
            times.prepare_ms += 1e3 * (time.perf_counter() - t0)
            return self._fail("too few points after down-sampling", times)
        # sparse frames (a far object, a small image) get distances to match their sampling
        spacing = src.spacing
        times.prepare_ms += 1e3 * (time.perf_counter() - t0)
        dists = [max(d, cfg.spacing_gain * spacing) for _, d in cfg.icp_stages]

        init = None if T_obj_cam_guess is None else np.asarray(T_obj_cam_guess, np.float64)
        used_coarse, inliers = False, 0
        if init is None or cfg.coarse_when == "always":
            T_c, inliers, ok_c = self._coarse_once(frame, src, spacing, times)
            if ok_c and self._near(T_c, init):
                init, used_coarse = T_c, True
        if init is None:
            return self._fail(f"coarse registration found too few inliers ({inliers})", times, inliers=inliers)
        res = self._refine(src, init, dists, times, strict=T_obj_cam_guess is None)
        if not res.ok and not used_coarse and cfg.coarse_when == "fallback":
            T_c, inliers, ok_c = self._coarse_once(frame, src, spacing, times)
            if ok_c and self._near(T_c, init):
                used_coarse = True
                res = self._refine(src, T_c, dists, times, strict=True)
        # a result that fits far worse than the recent frames did is often a wrong local minimum
        # (the jug's body turned by one facet): the search looks for a better one near the guess
        can_search = cfg.search and search and T_obj_cam_guess is not None
        suspect = res.ok and res.rmse > self.recheck_rmse
        rechecked = suspect and can_search
        if can_search and (suspect or not res.ok):
            for T_s in self._search(src, np.asarray(T_obj_cam_guess, np.float64), times):
                r = self._refine(src, T_s, dists, times, strict=True)
                if r.ok and (not res.ok or r.rmse < res.rmse):
                    res, used_coarse = r, True
                    if not suspect:
                        break
        if not res.ok:
            return self._fail(res.reason, times, res.fitness, res.rmse, used_coarse, inliers)
        self._rmses.append(res.rmse)
        return RegistrationResult(
            ok=True,
            T_obj_cam=res.T,
            covariance=self._covariance(res.fit),
            fitness=res.fitness,
            rmse=res.rmse,
            used_coarse=used_coarse,
            coarse_inliers=inliers,
            constraint=res.fit.weakest,
            reason="",
            times=times,
            rechecked=rechecked,
        )

    # -- stages

    def _coarse_once(self, frame: Frame, src: _Pyramid, spacing: float, times: RegistrationTimes):
        """The coarse stage's result for this frame and target, computed on the frame's first
        call only (it does not depend on the guess)."""
        if frame.coarse is None or frame.coarse[0] != self._target_version:
            frame.coarse = (self._target_version, self._coarse(src, spacing, times))
        return frame.coarse[1]

    def _coarse(self, src: _Pyramid, spacing: float, times: RegistrationTimes) -> tuple[np.ndarray, int, bool]:
        o3d = _o3d()
        cfg = self.cfg
        t0 = time.perf_counter()
        # no finer than either cloud's sampling: KISS-Matcher crashes (SIGSEGV) when the normal
        # radius leaves the points without neighbours, as on a small first view of a far object
        voxel = max(cfg.coarse_voxel, spacing, self._target.spacing)
        s_pc, s_f = src.coarse(voxel)
        t_pc, t_f = self._target.coarse(voxel)
        t1 = time.perf_counter()
        times.prepare_ms += 1e3 * (t1 - t0)
        if min(len(s_pc.points), len(t_pc.points)) < cfg.min_coarse_inliers:
            return np.eye(4), 0, False
        if cfg.coarse == "kiss_matcher":
            import kiss_matcher

            kcfg = kiss_matcher.KISSMatcherConfig(voxel, normal_r_gain=cfg.kiss_normal_r_gain,
                                                  fpfh_r_gain=cfg.kiss_fpfh_r_gain)
            km = kiss_matcher.KISSMatcher(kcfg)
            sol = km.estimate(np.asarray(s_pc.points), np.asarray(t_pc.points))
            inliers = int(km.get_num_final_inliers())
            T = np.eye(4)
            T[:3, :3] = np.asarray(sol.rotation)
            T[:3, 3] = np.asarray(sol.translation).ravel()
        else:
            reg = o3d.pipelines.registration
            o3d.utility.random.seed(cfg.seed + self._calls)
            self._calls += 1
            dist = 1.5 * voxel
            r = reg.registration_ransac_based_on_feature_matching(
                s_pc, t_pc, s_f, t_f, True, dist, reg.TransformationEstimationPointToPoint(False), 3,
                [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
                reg.RANSACConvergenceCriteria(100000, 0.999))
            T = np.asarray(r.transformation).copy()
            inliers = len(r.correspondence_set)
        times.coarse_ms += 1e3 * (time.perf_counter() - t1)
        ok = inliers >= cfg.min_coarse_inliers and np.isfinite(T).all()
        return T, inliers, ok

    def _refine(self, src: _Pyramid, init: np.ndarray, dists: list[float], times: RegistrationTimes,
                strict: bool = False) -> _Refined:
        """Coarse-to-fine ICP from ``init``, judged by the success test (the strict one when asked).

        ``point_to_plane+colored_icp``: point-to-plane, and where its result leaves a direction
        weakly pinned (weakest below ``colored_below``: a face and a sliver of another), Colored
        ICP from the same start, whose result is kept if it passes."""
        cfg = self.cfg
        if cfg.fine != "point_to_plane+colored_icp":
            return self._icp(src, init, dists, times, strict, colored=cfg.fine == "colored_icp")
        res = self._icp(src, init, dists, times, strict, colored=False)
        # Colored ICP pins a sliding direction of a frame that lies on P; a frame that mostly
        # missed P from this start (fitness below the test's) is not what it is for
        overlaps = res.fitness >= (cfg.strict_fitness if strict else cfg.min_fitness)
        if overlaps and res.fit is not None and np.isfinite(res.fit.rmse) and res.fit.weakest < cfg.colored_below:
            alt = self._icp(src, init, dists, times, strict, colored=True)
            if alt.ok:
                return alt
        return res

    def _icp(self, src: _Pyramid, init: np.ndarray, dists: list[float], times: RegistrationTimes, strict: bool,
             colored: bool) -> _Refined:
        o3d = _o3d()
        reg = o3d.pipelines.registration
        cfg = self.cfg
        t0 = time.perf_counter()
        T = init
        crit = reg.ICPConvergenceCriteria(relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=cfg.icp_iterations)
        try:
            n = len(dists)
            for i, (dist, s, t) in enumerate(zip(dists, src.levels, self._target.levels)):
                # Tukey's kernel: points of a side seen for the first time find the edge of an old one
                # within reach and would drag the frame across; robust weights let them go. Colored ICP
                # needs it even more: without it, one Gauss-Newton step on a textured plane can throw
                # the frame a metre away (docs/registration.md)
                kernel = reg.TukeyLoss(k=cfg.tukey_gain * dist)
                if colored and i >= n - cfg.colored_stages:
                    if cfg.colored_crop:  # Open3D fits P's colour gradients afresh on every call
                        t = _crop_near(t, np.asarray(s.points) @ T[:3, :3].T + T[:3, 3], 3.0 * dist)
                        if not len(t.points):
                            raise RuntimeError("no point of P within reach of the frame")
                    r = reg.registration_colored_icp(
                        s, t, dist, T, reg.TransformationEstimationForColoredICP(cfg.colored_lambda, kernel), crit)
                else:
                    r = reg.registration_icp(s, t, dist, T, reg.TransformationEstimationPointToPlane(kernel), crit)
                T = np.asarray(r.transformation).copy()
            fitness = float(r.fitness)
            fit = _plane_fit(s, t, T, np.asarray(r.correspondence_set))
        except RuntimeError as err:  # Colored ICP: "No correspondences found" when the guess is too far off
            times.fine_ms += 1e3 * (time.perf_counter() - t0)
            return _Refined(ok=False, T=None, fitness=0.0, fit=None, reason=f"refinement failed: {err}")
        times.fine_ms += 1e3 * (time.perf_counter() - t0)
        why = ""
        min_fitness, max_rmse, min_constraint = ((cfg.strict_fitness, cfg.strict_rmse, cfg.strict_constraint) if strict
                                                 else (cfg.min_fitness, cfg.max_rmse, cfg.min_constraint))
        if not np.isfinite(T).all():
            why = "refinement diverged"
        elif fitness < min_fitness:
            why = f"fitness {fitness:.2f} < {min_fitness}"
        elif fit.rmse > max_rmse:
            why = f"point-to-plane RMSE {1e3 * fit.rmse:.1f} mm > {1e3 * max_rmse:.1f} mm"
        elif fit.weakest < min_constraint:  # a plane, or a sliver of one, fits anywhere along itself
            why = f"degenerate: weakest direction {fit.weakest:.4f} < {min_constraint}"
        return _Refined(ok=not why, T=None if why else T, fitness=fitness, fit=fit, reason=why)

    @property
    def recheck_rmse(self) -> float:
        """Above this RMSE a result is rechecked (inf before any frame was accepted, or when off)."""
        cfg = self.cfg
        if cfg.recheck_window <= 0 or cfg.recheck_gain <= 0 or not self._rmses:
            return float("inf")
        return max(cfg.recheck_floor, cfg.recheck_gain * float(np.median(self._rmses)))

    def _search(self, src: _Pyramid, guess: np.ndarray, times: RegistrationTimes) -> list[np.ndarray]:
        """Starting poses for a lost track: the guess turned about O's vertical and shifted on a
        grid, scored by the share of the frame's points that land next to P; the best few.

        The grid is centred where the frame's centroid would meet P's and spans P's extent, so it
        finds the object however far the prediction has run; turns stay near the guess, which
        keeps a box from being taken for itself turned by 90 degrees."""
        cfg = self.cfg
        t0 = time.perf_counter()
        step = cfg.search_step
        tgt = np.asarray(self._target.levels[0].points)
        # P's occupied cells, grown by one: a point scores when it lands within about a cell of P
        near = CellSet(tgt, step)
        p = np.asarray(src.levels[0].points)
        if len(p) > cfg.search_points:
            p = p[np.linspace(0, len(p) - 1, cfg.search_points).astype(int)]
        p = p @ guess[:3, :3].T + guess[:3, 3]
        c = p.mean(0)
        lo, hi = tgt.min(0), tgt.max(0)
        half = 0.5 * (hi - lo)
        offset = 0.5 * (lo + hi) - c
        offset[2] = 0.0  # the object stays on the floor: no vertical search
        g = np.arange(-1.0, 1.0 + 1e-9, step / max(half[:2].max(), step))
        yaws = np.radians(np.arange(cfg.search_yaw_deg[0], cfg.search_yaw_deg[1] + 1e-9, cfg.search_yaw_deg[2]))
        shifts = np.stack(np.meshgrid(g * half[0], g * half[1], [0.0], indexing="ij"), -1).reshape(-1, 3)
        cands, scores = [], []
        for yaw in yaws:
            cz, sz = np.cos(yaw), np.sin(yaw)
            Rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
            q = (p - c) @ Rz.T + c + offset
            hit = near.contains((q[None] + shifts[:, None]).reshape(-1, 3)).reshape(len(shifts), -1).mean(1)
            for j in np.argsort(-hit)[: cfg.search_tries]:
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
            if len(best) == cfg.search_tries:
                break
        times.coarse_ms += 1e3 * (time.perf_counter() - t0)
        return best

    def _near(self, T: np.ndarray, guess: np.ndarray | None) -> bool:
        """A coarse result is believable: no guess to contradict it, or close to the guess (a
        global matcher happily returns a box turned by 90 degrees)."""
        if guess is None:
            return True
        D = guess @ np.linalg.inv(T)  # the object's move in O between the two (not the camera's: no lever arm)
        ang = np.degrees(np.arccos(np.clip((np.trace(D[:3, :3]) - 1) / 2, -1.0, 1.0)))
        return bool(ang <= self.cfg.max_jump_deg and np.linalg.norm(D[:3, 3]) <= self.cfg.max_jump_m)

    def _covariance(self, fit: _PlaneFit) -> np.ndarray:
        """Covariance [6, 6] of the result: rmse^2 (sum J^T J)^-1 over the last stage's
        point-to-plane correspondences, times ``cov_inflation``.

        J is for a left perturbation of T_obj_cam in O, T' = Exp(d) T; then T_world_obj' =
        T_world_obj Exp(-d), a right perturbation in O with the same covariance, in gtsam's
        (rotation, translation) order."""
        sigma2 = max(fit.rmse, 1e-4) ** 2
        cov = sigma2 * np.linalg.inv(fit.info)
        return 0.5 * (cov + cov.T) * self.cfg.cov_inflation

    def _fail(self, why, times, fitness=0.0, rmse=0.0, used_coarse=False, inliers=0) -> RegistrationResult:
        log.debug("registration failed: %s", why)
        return RegistrationResult(ok=False, T_obj_cam=None, covariance=None, fitness=fitness, rmse=rmse,
                                  used_coarse=used_coarse, coarse_inliers=inliers, constraint=0.0, reason=why,
                                  times=times)
