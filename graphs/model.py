"""The constant-twist motion model on SE(3) x R^6, with gtsam.Pose3 Lie machinery.

State (T, w): T = T_world_obj, w the body twist per unit time, both in gtsam's tangent
order (rotation, translation). Error state (dxi, dw) in R^12 with T = T_hat Exp(dxi)
(right perturbation) and w = w_hat + dw. One step of length dt:

    T' = T Exp(w dt),   w' = w,   plus noise (n_T, n_w) ~ N(0, Q): T' <- T' Exp(n_T), w' += n_w

whose Jacobian in error coordinates is

    F = [[Ad(Exp(w dt)^-1), J_r(w dt) dt],
         [0,                I           ]]

with J_r the right Jacobian of Exp (what ``Pose3.Expmap(xi, H)`` returns in H).
"""

from __future__ import annotations

import gtsam
import numpy as np


def to_pose(T: np.ndarray) -> gtsam.Pose3:
    return gtsam.Pose3(np.asarray(T, dtype=float))


def propagate(T: gtsam.Pose3, w: np.ndarray, dt: float, F: np.ndarray | None = None):
    """(T Exp(w dt), F [12, 12]) for one step of the constant-twist model.

    ``F``: an optional [12, 12] array to fill (its lower rows must already be [0 I]).
    """
    J_exp = np.empty((6, 6), order="F")
    E = gtsam.Pose3.Expmap(w * dt, J_exp)
    if F is None:
        F = np.eye(12)
    F[:6, :6] = E.inverse().AdjointMap()  # d(T E)/dT in right perturbations
    F[:6, 6:] = J_exp * dt  # d(T E)/dE = I, times dE/dw = J_r(w dt) dt
    return T.compose(E), F


def motion_error(T1: gtsam.Pose3, w1: np.ndarray, T2: gtsam.Pose3, dt: float, jacobians: bool = False):
    """Residual Log((T1 Exp(w1 dt))^-1 T2) [6] of the smoother's pose-motion factor.

    With ``jacobians``: also (J_T1, J_w1, J_T2), each [6, 6], w.r.t. right perturbations of
    T1 and T2 and additive ones of w1.
    """
    if not jacobians:
        return gtsam.Pose3.Logmap(T1.compose(gtsam.Pose3.Expmap(w1 * dt)).between(T2))
    J_exp = np.zeros((6, 6), order="F")
    E = gtsam.Pose3.Expmap(w1 * dt, J_exp)
    Hc1, Hc2 = np.zeros((6, 6), order="F"), np.zeros((6, 6), order="F")
    P = T1.compose(E, Hc1, Hc2)
    Hb1, Hb2 = np.zeros((6, 6), order="F"), np.zeros((6, 6), order="F")
    D = P.between(T2, Hb1, Hb2)
    Hl = np.zeros((6, 6), order="F")
    e = gtsam.Pose3.Logmap(D, Hl)
    A = Hl @ Hb1
    return e, (A @ Hc1, A @ Hc2 @ J_exp * dt, Hl @ Hb2)
