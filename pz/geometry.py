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
