"""The paper's EKF on SE(3) x R^6 (supplementary A.1), built on gtsam.Pose3.

Predict: T = T Exp(w dt), P = F P F^T + Q (F from ``graphs.model.propagate``).
Update with a pose measurement: y = Log(T^-1 T_meas), H = [I6 0], S = H P H^T + R,
K = P H^T S^-1, dx = K y, T = T Exp(dxi), w = w + dw, and the covariance in Joseph form
P = (I - K H) P (I - K H)^T + K R K^T, symmetrised, so it stays positive definite.
"""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np

from pz.config import checked

from .base import Estimator, Innovation, ModelConfig, ObjectState, check_covariance, check_measurement
from .model import propagate, to_pose

H = np.hstack([np.eye(6), np.zeros((6, 6))])
I12 = np.eye(12)


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class EKFConfig:
    """The Lie EKF: only the shared model."""

    model: ModelConfig = ModelConfig()


class LieEKF(Estimator):
    """Error-state EKF on (T, w) with right-perturbation errors."""

    def __init__(self, cfg: EKFConfig = EKFConfig()):
        super().__init__(cfg.model)
        self.cfg = cfg
        self.T: gtsam.Pose3 | None = None
        self.w = np.zeros(6)
        self.P = np.zeros((12, 12))
        self._F = np.eye(12)  # reused: propagate fills its upper rows

    def initialise(self, T_world_obj, twist=None, P0=None) -> None:
        self.T = to_pose(check_measurement(T_world_obj))
        self.w = np.zeros(6) if twist is None else np.asarray(twist, float).copy()
        P0 = self.model.P0 if P0 is None else check_covariance(P0, 12, "initial covariance P0", definite=False)
        self.P = P0.copy()
        self.last = None

    def predict(self, dt=None) -> None:
        self._require()
        dt = self.model.dt if dt is None else dt
        self.T, F = propagate(self.T, self.w, dt, self._F)
        P = F.dot(self.P).dot(F.T)  # .dot: a third of matmul's overhead on 12x12
        self.P = 0.5 * (P + P.T) + self.Q

    def update(self, T_meas, R=None) -> Innovation:
        self._require()
        R = self.R if R is None else check_covariance(R)
        inn, S_inv = self._innovation(self.T, self.P, check_measurement(T_meas), R)
        self.last = inn
        if not inn.accepted:
            return inn
        K = self.P[:, :6].dot(S_inv)  # P H^T S^-1
        dx = K.dot(inn.y)
        self.T = self.T.compose(gtsam.Pose3.Expmap(dx[:6]))
        self.w = self.w + dx[6:]
        A = I12.copy()
        A[:, :6] -= K  # I - K H with H = [I 0]
        self.P = A.dot(self.P).dot(A.T) + K.dot(R).dot(K.T)
        self.P = 0.5 * (self.P + self.P.T)
        return inn

    def state(self) -> ObjectState:
        self._require()
        return ObjectState(T_world_obj=self.T.matrix(), twist=self.w.copy(), P=self.P.copy())

    def uncertainty(self) -> float:
        return float(np.trace(self.P))

    def _require(self):
        if self.T is None:
            raise RuntimeError("estimator used before initialise()")
