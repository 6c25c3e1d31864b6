"""Scripted agents that use ground truth, for measuring the pipeline apart from any policy.

``follow``: keeps the object in view at about 1.5-2 m (turns towards the true object,
steps forward when it is far). ``orbit``: circles a standing object so that every side
is seen. Both are harnesses for benchmarks and tests, never policies.
"""

from __future__ import annotations

import math

import numpy as np

from pz.sim import Action, World


def _bearing(world: World, x: float, y: float) -> tuple[float, float]:
    a = world.agent
    d = math.hypot(x - a.x, y - a.y)
    b = math.atan2(y - a.y, x - a.x) - a.yaw
    return d, (b + math.pi) % (2 * math.pi) - math.pi


def follow_action(world: World, far: float = 2.0, turn_tol_deg: float = 8.0) -> Action:
    """Turn towards the true object; step forward when it is farther than ``far``."""
    d, b = _bearing(world, world.obj.x, world.obj.y)
    if abs(b) > math.radians(turn_tol_deg):
        return Action.TURN_LEFT if b > 0 else Action.TURN_RIGHT
    if d > far:
        return Action.FORWARD
    return Action.STAY


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """(rotation error in degrees, translation error in mm) between two poses."""
    dR = T_est[:3, :3].T @ T_true[:3, :3]
    ang = math.degrees(math.acos(float(np.clip((np.trace(dR) - 1) / 2, -1.0, 1.0))))
    return ang, 1e3 * float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3]))
