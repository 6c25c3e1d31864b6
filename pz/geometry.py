"""Small rigid-transform helpers on 4x4 float64 matrices (``T_a_b`` maps b into a)."""

from __future__ import annotations

import math

import numpy as np


def planar_pose(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """T_world_body of a body at (x, y, z) turned by ``yaw`` [rad] about the world z axis."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = (x, y, z)
    return T


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in mm) between two poses."""
    dR = T_est[:3, :3].T @ T_true[:3, :3]
    ang = math.degrees(math.acos(float(np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0))))
    return ang, 1e3 * float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
