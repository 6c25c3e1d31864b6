"""Reconstruction metrics against the ground-truth surface samples, in the true object frame.

Coverage: share of GT points with a reconstructed point within tau (1 cm in the paper).
Completeness: mean distance from each GT point to the nearest reconstructed point.
AUC: the area under coverage(step) over the step budget, normalised to [0, 1].
The reconstruction P lives in the frame O fixed at the first detection; ``to_truth_frame``
carries it into the true object frame through the estimated and the true pose at that
step, so errors of the initial pose and of registration count against it.
"""

from __future__ import annotations

import numpy as np

from .geometry import pose_error


def to_truth_frame(points_O: np.ndarray, T_world_O: np.ndarray, T_world_true: np.ndarray) -> np.ndarray:
    """P [N, 3] from O into the true object frame: T_true^-1 T_world_O p."""
    T = np.linalg.inv(T_world_true) @ T_world_O
    return points_O @ T[:3, :3].T + T[:3, 3]


def nearest_distances(gt: np.ndarray, rec: np.ndarray) -> np.ndarray:
    """Distance [N_gt] from each GT point to its nearest reconstructed point (inf if none)."""
    if not len(rec):
        return np.full(len(gt), np.inf)
    from scipy.spatial import cKDTree

    return cKDTree(rec).query(gt, k=1, workers=1)[0]


def coverage(gt: np.ndarray, rec: np.ndarray, tau: float = 0.01) -> float:
    """Percent of GT points with a reconstructed point within ``tau`` metres."""
    return 100.0 * float(np.mean(nearest_distances(gt, rec) <= tau))


def completeness_cm(gt: np.ndarray, rec: np.ndarray) -> float:
    """Mean GT-to-reconstruction nearest distance, centimetres (inf for an empty reconstruction)."""
    return 100.0 * float(np.mean(nearest_distances(gt, rec)))


def coverage_bounded(gt: np.ndarray, rec: np.ndarray, tau: float = 0.01) -> float:
    """``coverage`` by a nearest-neighbour search that stops at ``tau`` (a GT point with nothing
    that near is settled early): the same number, several times faster on a sparse P."""
    if not len(rec):
        return 0.0
    from scipy.spatial import cKDTree

    d = cKDTree(rec).query(gt, k=1, distance_upper_bound=tau, workers=1)[0]
    return 100.0 * float(np.mean(d <= tau))


class CoverageTracker:
    """``coverage_bounded`` of a growing ``VoxelCloud``, kept up to date from the voxels that
    changed since the last call instead of searched afresh: the same number at every call.

    Each GT point remembers a voxel closer than tau (its witness). After some merges only GT
    points without one, or whose witness moved, can change: an uncovered point is still farther
    than tau from every voxel that did not move, so only the changed voxels are searched for it;
    a point whose witness moved and that no changed voxel covers is searched against all of P."""

    def __init__(self, gt: np.ndarray, tau: float = 0.01):
        self.gt, self.tau = np.asarray(gt, np.float64), float(tau)
        self._cell = self.tau * (1 + 1e-9)  # a point closer than tau lies in a neighbouring cell, rounding included
        self._inside2 = (self.tau * (1 - 1e-9)) ** 2  # a witness this near covers under any rounding
        self._reset(None)

    def _reset(self, T: np.ndarray | None) -> None:
        self._T, self._version = T, 0
        self._witness = np.full(len(self.gt), -1, np.int64)  # a voxel's key, -1: none within tau

    def _nearest(self, gt: np.ndarray, points: np.ndarray, keys: np.ndarray) -> np.ndarray:
        """The key [N] of a point closer than tau to each of ``gt``, -1 for none, decided as
        ``coverage_bounded`` decides it."""
        from scipy.spatial import cKDTree

        d, j = cKDTree(points).query(gt, k=1, distance_upper_bound=self.tau, workers=1)
        hit = d <= self.tau
        return np.where(hit, keys[np.minimum(j, len(keys) - 1)], -1)

    def coverage(self, cloud, T_world_O: np.ndarray, T_world_true: np.ndarray) -> float:
        """Percent of GT points closer than tau to P (``cloud``, in O) placed as
        ``reconstruction_scores`` places it."""
        from .cloud import CellSet

        T = (np.asarray(T_world_O, np.float64), np.asarray(T_world_true, np.float64))
        if self._T is None or not all(np.array_equal(a, b) for a, b in zip(T, self._T)):
            self._reset(T)
        rows = cloud.changed_since(self._version)
        self._version = cloud.version
        if not len(rows):
            return 100.0 * float(np.mean(self._witness >= 0))
        rec, keys = to_truth_frame(cloud.points, *T), cloud.keys  # the very numbers the full score uses
        changed = np.zeros(len(keys), bool)
        changed[rows] = True
        held = np.flatnonzero(self._witness >= 0)
        at = np.searchsorted(keys, self._witness[held])  # a voxel never leaves P
        moved_now = changed[at]  # the witnesses that moved
        held, at = held[moved_now], at[moved_now]
        gone = np.sum((self.gt[held] - rec[at]) ** 2, axis=1) >= self._inside2  # near tau: searched again
        moved = held[gone]
        self._witness[moved] = -1
        ask = np.flatnonzero(self._witness < 0)
        ask = ask[CellSet(rec[rows], self._cell).contains(self.gt[ask])]  # only near a changed voxel
        if len(ask):
            self._witness[ask] = self._nearest(self.gt[ask], rec[rows], keys[rows])
        lost = moved[self._witness[moved] < 0]
        if len(lost):  # an unchanged voxel may still cover these
            near = np.flatnonzero(CellSet(self.gt[lost], self._cell).contains(rec))
            if len(near):
                self._witness[lost] = self._nearest(self.gt[lost], rec[near], keys[near])
        return 100.0 * float(np.mean(self._witness >= 0))


def reconstruction_scores(points_O: np.ndarray, T_world_O: np.ndarray, T_world_true: np.ndarray, gt: np.ndarray,
                          tau: float = 0.01, completeness: bool = True) -> tuple[float, float]:
    """(coverage %, completeness cm) of P [N, 3] in O, placed by the estimated pose of O at the
    first detection and read back through the true pose there (``to_truth_frame``).
    ``completeness=False`` skips the unbounded search and returns NaN for it."""
    rec = to_truth_frame(points_O, T_world_O, T_world_true)
    if not completeness:
        return coverage_bounded(gt, rec, tau), float("nan")
    d = nearest_distances(gt, rec)
    return 100.0 * float(np.mean(d <= tau)), 100.0 * float(np.mean(d))


def auc(curve, steps: int | None = None) -> float:
    """Area under a coverage curve (percent after each step 0 .. n-1), by the trapezoid rule,
    over ``steps`` steps (default: the curve's length; a shorter curve is 0 after its end),
    divided by the area of a curve at 100 % throughout: 1 for full coverage from the first
    step, 0 for none."""
    c = np.asarray(curve, dtype=np.float64)
    n = len(c) if steps is None else int(steps)
    if n < 2:
        raise ValueError(f"an AUC needs a budget of at least 2 steps, got {n}")
    if len(c) > n:
        raise ValueError(f"the curve has {len(c)} steps, more than the budget of {n}")
    if not np.isfinite(c).all() or (c < 0).any() or (c > 100).any():
        raise ValueError("coverage values must be finite percentages in [0, 100]")
    c = np.concatenate([c, np.zeros(n - len(c))])
    area = float(np.sum(c[1:] + c[:-1]) / 2.0)
    return area / (100.0 * (n - 1))


def tracking_rmse(T_est: np.ndarray, T_true: np.ndarray, first: int) -> tuple[float, float]:
    """RMS rotation (degrees) and translation (mm) error of the estimated pose of O, T_est
    [steps, 4, 4], over the steps from ``first`` (the first detection, where O was fixed) on,
    against the true motion carried into O: T_true(k) T_true(first)^-1 T_est(first).
    (nan, nan) when the object was never detected."""
    if first < 0:
        return float("nan"), float("nan")
    X = np.linalg.inv(T_true[first]) @ T_est[first]
    err = np.array([pose_error(T_est[k], T_true[k] @ X) for k in range(first, len(T_est))])
    return float(np.sqrt(np.mean(err[:, 0] ** 2))), float(np.sqrt(np.mean(err[:, 1] ** 2)))


def measurement_noise(T_meas: np.ndarray, T_true: np.ndarray, T_origin: np.ndarray, first: int,
                      r: np.ndarray) -> dict:
    """How far the pose measurements T_meas [steps, 4, 4] (NaN where there was none) lie from
    the true pose of O, T_true(k) T_true(first)^-1 T_origin, against the measurement noise R
    (variances ``r`` [6], gtsam's order: rotation, translation).

    ``meas_rmse_deg`` / ``meas_rmse_mm``: RMS rotation and translation error;
    ``meas_nees``: the mean of e^T R^-1 e over the measurements, e = Log(T_meas^-1 T_true) [6]:
    6 when R is the real noise, below it when R overstates the noise (then the NIS falls
    below chi-square(6) too, and the paper's tau_n = 0.5 can be met); all nan without a
    measurement."""
    import gtsam

    k = [i for i in range(max(first, 0), len(T_meas)) if first >= 0 and np.isfinite(T_meas[i]).all()]
    if not k:
        return {"meas_rmse_deg": float("nan"), "meas_rmse_mm": float("nan"), "meas_nees": float("nan")}
    X = np.linalg.inv(T_true[first]) @ T_origin
    e = np.array([gtsam.Pose3.Logmap(gtsam.Pose3(T_meas[i]).between(gtsam.Pose3(T_true[i] @ X))) for i in k])
    return {"meas_rmse_deg": float(np.degrees(np.sqrt(np.mean(np.sum(e[:, :3] ** 2, 1))))),
            "meas_rmse_mm": 1e3 * float(np.sqrt(np.mean(np.sum(e[:, 3:] ** 2, 1)))),
            "meas_nees": float(np.mean(np.sum(e ** 2 / np.asarray(r, float), 1)))}
