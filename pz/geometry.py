"""Small rigid-transform helpers on 4x4 float64 matrices (``T_a_b`` maps b into a)."""

from __future__ import annotations

import numpy as np


def planar_pose(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    """T_world_body of a body at (x, y, z) turned by ``yaw`` [rad] about the world z axis."""
    c, s = np.cos(yaw), np.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = (x, y, z)
    return T


def invert(T_a_b: np.ndarray) -> np.ndarray:
    """T_b_a from T_a_b, using the orthonormal rotation block."""
    R, t = T_a_b[:3, :3], T_a_b[:3, 3]
    T = np.eye(4)
    T[:3, :3] = R.T
    T[:3, 3] = -R.T @ t
    return T


def transform_points(T_a_b: np.ndarray, p_b: np.ndarray) -> np.ndarray:
    """Points [N, 3] of frame b expressed in frame a."""
    return p_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi
