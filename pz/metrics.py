"""Reconstruction metrics against the ground-truth surface samples, in the true object frame.

Coverage: share of GT points with a reconstructed point within tau (1 cm in the paper).
Completeness: mean distance from each GT point to the nearest reconstructed point.
The reconstruction P lives in the frame O fixed at the first detection; ``to_truth_frame``
carries it into the true object frame through the estimated and the true pose at that
step, so errors of the initial pose and of registration count against it.
"""

from __future__ import annotations

import numpy as np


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
