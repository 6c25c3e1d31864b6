"""A fixed-lag smoother over the same constant-twist model: gtsam iSAM2 with a sliding window.

Per step k, only the new factors and values go to ``IncrementalFixedLagSmoother.update``:
a pose-motion factor on (X(k-1), W(k-1), X(k)) with residual Log((X_{k-1} Exp(W_{k-1} dt))^-1 X_k)
and noise Q_pose (a Python ``CustomFactor`` with analytic Jacobians), a twist random walk
``BetweenFactorVector`` on (W(k-1), W(k)) with noise Q_twist, and, when measured, a
``PriorFactorPose3`` on X(k) with noise R (optionally under a robust kernel). Variables
older than the lag are marginalised out by the smoother.

NIS and U come from the smoother's joint marginal covariance of the newest (X, W): the
prediction for step k is that marginal at k-1 pushed through the model's F and Q, exactly
the EKF's prediction, so both estimators' gates read the same statistics.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import gtsam
import numpy as np

from pz.config import Count, Positive, checked

from .base import Estimator, Innovation, ModelConfig, ObjectState, check_choice, check_covariance, check_measurement
from .keys import W, X
from .model import motion_error, propagate, to_pose

ROBUST = ("none", "huber", "cauchy")


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class FixedLagConfig:
    """The fixed-lag smoother."""

    model: ModelConfig = ModelConfig()
    lag_steps: Count = 10  # steps kept in the window before marginalisation
    robust: str = "none"  # kernel on the pose measurements: none, huber or cauchy
    robust_k: Positive = 2.0  # kernel width, in standard deviations of the whitened residual
    relinearize_threshold: Positive = 1e-3  # iSAM2 relinearisation threshold

    def __post_init__(self):
        check_choice("robust kernel", self.robust, ROBUST)


def _motion_factor_error(dt: float, this: gtsam.CustomFactor, values: gtsam.Values, H):
    k1, kw, k2 = this.keys()
    T1, w1, T2 = values.atPose3(k1), values.atVector(kw), values.atPose3(k2)
    if H is None:
        return motion_error(T1, w1, T2, dt)
    e, (J1, Jw, J2) = motion_error(T1, w1, T2, dt, jacobians=True)
    H[0], H[1], H[2] = J1, Jw, J2
    return e


class FixedLagSmoother(Estimator):
    """Fixed-lag smoothing of (X(k), W(k)) with gtsam's IncrementalFixedLagSmoother."""

    def __init__(self, cfg: FixedLagConfig = FixedLagConfig()):
        super().__init__(cfg.model)
        self.cfg = cfg
        m = cfg.model
        self._noise_pose = gtsam.noiseModel.Diagonal.Variances(np.asarray(m.q_pose, float))
        self._noise_twist = gtsam.noiseModel.Diagonal.Variances(np.asarray(m.q_twist, float))
        self._k = -1
        self.smoother = None

    # -- interface

    def initialise(self, T_world_obj, twist=None, P0=None) -> None:
        T0 = to_pose(check_measurement(T_world_obj))
        w0 = np.zeros(6) if twist is None else np.asarray(twist, float).copy()
        P0 = self.model.P0 if P0 is None else check_covariance(P0, 12, "initial covariance P0", definite=False)
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(self.cfg.relinearize_threshold)
        params.relinearizeSkip = 1
        self.smoother = gtsam.IncrementalFixedLagSmoother(float(self.cfg.lag_steps) * self.model.dt, params)
        self._k, self._t = 0, 0.0
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        graph.add(gtsam.PriorFactorPose3(X(0), T0, gtsam.noiseModel.Gaussian.Covariance(P0[:6, :6])))
        graph.add(gtsam.PriorFactorVector(W(0), w0, gtsam.noiseModel.Gaussian.Covariance(P0[6:, 6:])))
        values.insert(X(0), T0)
        values.insert(W(0), w0)
        self._pending = (graph, values, {X(0): 0.0, W(0): 0.0})
        self._pred = None
        self._measured = False
        self._estimate = (T0, w0, P0.copy())
        self.last = None

    def predict(self, dt=None) -> None:
        self._require()
        self._flush()
        dt = self.model.dt if dt is None else dt
        T, w, P = self._estimate
        T_pred, F = propagate(T, w, dt)
        P_pred = F.dot(P).dot(F.T) + self.Q
        k, self._k = self._k, self._k + 1
        self._t += dt
        graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        graph.add(gtsam.CustomFactor(self._noise_pose, [X(k), W(k), X(k + 1)], partial(_motion_factor_error, dt)))
        graph.add(gtsam.BetweenFactorVector(W(k), W(k + 1), np.zeros(6), self._noise_twist))
        values.insert(X(k + 1), T_pred)
        values.insert(W(k + 1), w)
        self._pending = (graph, values, {X(k + 1): self._t, W(k + 1): self._t})
        self._pred = (T_pred, w, 0.5 * (P_pred + P_pred.T))
        self._measured = False
        self._estimate = self._pred  # until flushed: the prediction is the estimate

    def update(self, T_meas, R=None) -> Innovation:
        self._require()
        if self._pred is None or self._measured:
            raise RuntimeError("update() must follow predict() (one measurement per step)")
        self._measured = True
        R = self.R if R is None else check_covariance(R)
        T_meas = check_measurement(T_meas)
        T_pred, _, P_pred = self._pred
        inn, _ = self._innovation(T_pred, P_pred, T_meas, R)
        self.last = inn
        if inn.accepted:
            noise = gtsam.noiseModel.Gaussian.Covariance(R)
            if self.cfg.robust != "none":
                est = (gtsam.noiseModel.mEstimator.Huber if self.cfg.robust == "huber"
                       else gtsam.noiseModel.mEstimator.Cauchy).Create(self.cfg.robust_k)
                noise = gtsam.noiseModel.Robust.Create(est, noise)
            if self._pending is None:  # state() already flushed this step's motion factors
                self._pending = (gtsam.NonlinearFactorGraph(), gtsam.Values(), {})
            self._pending[0].add(gtsam.PriorFactorPose3(X(self._k), to_pose(T_meas), noise))
        self._flush()
        return inn

    def state(self) -> ObjectState:
        self._require()
        self._flush()
        T, w, P = self._estimate
        return ObjectState(T_world_obj=T.matrix(), twist=w.copy(), P=P.copy())

    def smoothed_poses(self) -> dict[int, np.ndarray]:
        """T_world_obj [4, 4] of every step still inside the window, by step index."""
        self._require()
        self._flush()
        est = self.smoother.calculateEstimate()
        return {k: est.atPose3(X(k)).matrix() for k in range(max(0, self._k - self.cfg.lag_steps), self._k + 1)
                if est.exists(X(k))}

    # -- internals

    def _flush(self) -> None:
        """Send the staged factors and values to the smoother and read back the newest state."""
        if self._pending is None:
            return
        graph, values, stamps = self._pending
        self._pending = None
        self.smoother.update(graph, values, stamps)
        est = self.smoother.calculateEstimate()
        k = self._k
        T, w = est.atPose3(X(k)), est.atVector(W(k))
        jm = self.smoother.getISAM2().jointMarginalCovariance([X(k), W(k)])
        P = np.block([[jm.at(X(k), X(k)), jm.at(X(k), W(k))], [jm.at(W(k), X(k)), jm.at(W(k), W(k))]])
        self._estimate = (T, w, 0.5 * (P + P.T))

    def _require(self):
        if self.smoother is None:
            raise RuntimeError("estimator used before initialise()")
