"""The coarse stage: a global registration with no guess (KISS-Matcher or FPFH with RANSAC)."""

from __future__ import annotations

import time

import numpy as np

from .clouds import Pyramid, o3d
from .config import RegistrationConfig
from .records import RegistrationTimes


def coarse(src: Pyramid, target: Pyramid, spacing: float, cfg: RegistrationConfig, next_seed,
           times: RegistrationTimes) -> tuple[np.ndarray, int, bool]:
    """(T camera -> O, inliers, believable) of the frame ``src`` against P; ``next_seed()`` gives
    RANSAC's random seed."""
    t0 = time.perf_counter()
    # no finer than either cloud's sampling: KISS-Matcher crashes (SIGSEGV) when the normal
    # radius leaves the points without neighbours, as on a small first view of a far object
    voxel = max(cfg.coarse.voxel, spacing, target.spacing)
    features = cfg.coarse.method == "fpfh"  # RANSAC's features; KISS-Matcher computes its own
    s_pc, s_f = src.coarse(voxel, features)
    t_pc, t_f = target.coarse(voxel, features)
    t1 = time.perf_counter()
    times.prepare_ms += 1e3 * (t1 - t0)
    if min(len(s_pc.points), len(t_pc.points)) < cfg.coarse.min_inliers:
        return np.eye(4), 0, False
    if cfg.coarse.method == "kiss_matcher":
        import kiss_matcher

        kcfg = kiss_matcher.KISSMatcherConfig(voxel, normal_r_gain=cfg.coarse.kiss_normal_r_gain,
                                              fpfh_r_gain=cfg.coarse.kiss_fpfh_r_gain)
        km = kiss_matcher.KISSMatcher(kcfg)
        sol = km.estimate(np.asarray(s_pc.points), np.asarray(t_pc.points))
        inliers = int(km.get_num_final_inliers())
        T = np.eye(4)
        T[:3, :3] = np.asarray(sol.rotation)
        T[:3, 3] = np.asarray(sol.translation).ravel()
    else:
        reg = o3d().pipelines.registration
        o3d().utility.random.seed(next_seed())
        dist = 1.5 * voxel
        r = reg.registration_ransac_based_on_feature_matching(
            s_pc, t_pc, s_f, t_f, True, dist, reg.TransformationEstimationPointToPoint(False), 3,
            [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
            reg.RANSACConvergenceCriteria(100000, 0.999))
        T = np.asarray(r.transformation).copy()
        inliers = len(r.correspondence_set)
    times.coarse_ms += 1e3 * (time.perf_counter() - t1)
    ok = inliers >= cfg.coarse.min_inliers and np.isfinite(T).all()
    return T, inliers, ok


def near(T: np.ndarray, guess: np.ndarray | None, cfg: RegistrationConfig) -> bool:
    """A coarse result is believable: no guess to contradict it, or close to the guess (a
    global matcher happily returns a box turned by 90 degrees)."""
    if guess is None:
        return True
    D = guess @ np.linalg.inv(T)  # the object's move in O between the two (not the camera's: no lever arm)
    ang = np.degrees(np.arccos(np.clip((np.trace(D[:3, :3]) - 1) / 2, -1.0, 1.0)))
    return bool(ang <= cfg.coarse.max_jump_deg and np.linalg.norm(D[:3, 3]) <= cfg.coarse.max_jump_m)
