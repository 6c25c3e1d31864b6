"""What every estimator of the object's motion offers, and the configuration they share.

Tangent order everywhere is gtsam's: (rotation, translation), for the pose and for the
body twist alike; covariances are 12x12 over (dxi, dw). The paper writes its twist noise
as diag(1e-4 x3, 5e-4 x3) with the larger entries on the angular part, which in our order
is ``q_twist = (5e-4, 5e-4, 5e-4, 1e-4, 1e-4, 1e-4)``.
"""

from __future__ import annotations

import abc
import dataclasses
import math

import gtsam
import numpy as np
from scipy.linalg import lapack as _lapack
from scipy.stats import chi2

from pz.config import NonNegative, Positive, checked

from .model import propagate, to_pose

CHI2_6_9999 = float(chi2.ppf(0.9999, 6))  # ~27.9: a measurement this far off is a gross outlier


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class ModelConfig:
    """The constant-twist model's noise; defaults are the paper's (supplementary Table 3)."""

    q_pose: tuple[NonNegative, ...] = (1e-4,) * 6  # process noise variances of the pose, per step, (rot, trans)
    q_twist: tuple[NonNegative, ...] = (5e-4, 5e-4, 5e-4, 1e-4, 1e-4, 1e-4)  # of the twist, per step, (rot, trans)
    r: tuple[Positive, ...] = (1e-3,) * 6  # measurement noise variances of a pose measurement, (rot, trans)
    p0: tuple[NonNegative, ...] = (1.0,) * 12  # initial variances of (pose, twist)
    dt: Positive = 1.0  # time per step (the twist is per unit of it)
    reject_outliers: bool = False  # drop measurements whose NIS exceeds outlier_nis
    outlier_nis: Positive = CHI2_6_9999  # NIS above which a measurement is flagged as an outlier

    def __post_init__(self):
        # a zero R can make the innovation singular; a negative variance, P indefinite (the fields' domains)
        for name, n in (("q_pose", 6), ("q_twist", 6), ("r", 6), ("p0", 12)):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name} must be {n} variances, got {getattr(self, name)}")

    @property
    def Q(self) -> np.ndarray:
        return np.diag(np.concatenate([self.q_pose, self.q_twist]))

    @property
    def R(self) -> np.ndarray:
        return np.diag(self.r)

    @property
    def P0(self) -> np.ndarray:
        return np.diag(self.p0)


@dataclasses.dataclass(slots=True, kw_only=True)
class Innovation:
    """One measurement's innovation y = Log(T_pred^-1 T_meas) and its statistics."""

    y: np.ndarray  # [6]
    S: np.ndarray  # [6, 6] innovation covariance H P H^T + R
    nis: float  # y^T S^-1 y
    accepted: bool  # the measurement entered the estimate
    outlier: bool  # nis > outlier_nis


@dataclasses.dataclass(frozen=True, kw_only=True)
class ObjectState:
    """Estimate at the current step."""

    T_world_obj: np.ndarray  # [4, 4]
    twist: np.ndarray  # [6] body twist per unit time, (rot, trans)
    P: np.ndarray  # [12, 12] covariance of (dxi, dw)

    @property
    def uncertainty(self) -> float:
        """U = tr(P), the paper's confidence statistic."""
        return float(np.trace(self.P))


@dataclasses.dataclass(frozen=True, kw_only=True)
class Forecast:
    """The next n poses predicted by the model (no measurements)."""

    T_world_obj: np.ndarray  # [n, 4, 4]
    P_pose: np.ndarray  # [n, 6, 6] covariance of each predicted pose


class Estimator(abc.ABC):
    """Estimates (T_world_obj, twist) of the object from pose measurements, one step at a time.

    A step is ``predict()`` then, when the object was registered, ``update(T_meas)``.
    Steps without a measurement predict only. No I/O, no clocks.
    """

    def __init__(self, model: ModelConfig):
        self.model = model
        self.Q, self.R = model.Q, model.R  # cached: the hot path reads them every step
        self.last: Innovation | None = None  # the latest update's innovation

    # -- interface

    @abc.abstractmethod
    def initialise(self, T_world_obj: np.ndarray, twist: np.ndarray | None = None,
                   P0: np.ndarray | None = None) -> None:
        """Start from a pose (and twist, default zero) with covariance P0 (default the config's)."""

    @abc.abstractmethod
    def predict(self, dt: float | None = None) -> None:
        """Advance one step of ``dt`` (default the config's) with the motion model."""

    @abc.abstractmethod
    def update(self, T_meas: np.ndarray, R: np.ndarray | None = None) -> Innovation:
        """Correct the prediction with a measured pose (covariance R, default the config's)."""

    @abc.abstractmethod
    def state(self) -> ObjectState:
        """The current estimate."""

    def uncertainty(self) -> float:
        """U = tr(P) of the current estimate (the gate's statistic)."""
        return self.state().uncertainty

    # -- shared

    def predict_ahead(self, n: int, dt: float | None = None) -> Forecast:
        """Poses and pose covariances of the next ``n`` steps from the current estimate."""
        dt = self.model.dt if dt is None else dt
        s = self.state()
        T, w, P = to_pose(s.T_world_obj), s.twist, s.P
        Q = self.Q
        poses, covs = np.empty((n, 4, 4)), np.empty((n, 6, 6))
        F = np.eye(12)
        for i in range(n):
            T, F = propagate(T, w, dt, F)
            P = F.dot(P).dot(F.T) + Q
            poses[i], covs[i] = T.matrix(), P[:6, :6]
        return Forecast(T_world_obj=poses, P_pose=covs)

    def _innovation(self, T_pred: gtsam.Pose3, P_pred: np.ndarray, T_meas: np.ndarray, R: np.ndarray):
        """(Innovation, S^-1) of a pose measurement against the prediction."""
        y = gtsam.Pose3.Logmap(T_pred.between(to_pose(T_meas)))
        S = P_pred[:6, :6] + R  # symmetric: the estimators keep P symmetric
        S_inv = inv_small(S)
        nis = float(y.dot(S_inv.dot(y)))
        outlier = nis > self.model.outlier_nis
        return Innovation(
            y=y, S=S, nis=nis, accepted=not (outlier and self.model.reject_outliers), outlier=outlier
        ), S_inv


def check_measurement(T_meas: np.ndarray) -> np.ndarray:
    """A 4x4 rigid transform, or ValueError (NaN, wrong shape, not a rotation)."""
    T = np.asarray(T_meas, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"pose measurement must be a 4x4 matrix, got shape {T.shape}")
    rows = T.tolist()  # plain floats: this runs every step
    if not math.isfinite(sum(rows[0]) + sum(rows[1]) + sum(rows[2]) + sum(rows[3])):
        raise ValueError("pose measurement contains NaN or infinite values")
    (a, b, c, _), (d, e, f, _), (g, h, i, _) = rows[:3]
    det = a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)
    off = max(abs(a * a + b * b + c * c - 1), abs(d * d + e * e + f * f - 1), abs(g * g + h * h + i * i - 1),
              abs(a * d + b * e + c * f), abs(a * g + b * h + c * i), abs(d * g + e * h + f * i), abs(det - 1))
    if off > 1e-6:
        raise ValueError("pose measurement's rotation block is not a rotation")
    return T


def check_covariance(R, n: int = 6, name: str = "measurement covariance R", definite: bool = True) -> np.ndarray:
    """An [n, n] symmetric positive definite (``definite``) or semidefinite matrix, or ValueError
    naming what is wrong with it."""
    R = np.asarray(R, dtype=float)
    if R.shape != (n, n):
        raise ValueError(f"{name} must be a {n}x{n} matrix, got shape {R.shape}")
    if not np.isfinite(R).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    if not np.allclose(R, R.T, rtol=1e-9, atol=1e-12):
        raise ValueError(f"{name} is not symmetric")
    lo = float(np.linalg.eigvalsh(R).min())
    if lo <= 0 if definite else lo < -1e-12 * max(1.0, float(np.abs(R).max())):
        kind = "positive definite (variances > 0)" if definite else "positive semidefinite (variances >= 0)"
        raise ValueError(f"{name} must be {kind}; its smallest eigenvalue is {lo:.3g}")
    return R


def inv_small(A: np.ndarray) -> np.ndarray:
    """Inverse of a small well-conditioned matrix by LU (LAPACK directly: a few us, not ten)."""
    lu, piv, info = _lapack.dgetrf(A)
    if info == 0:
        inv, info = _lapack.dgetri(lu, piv)
    if info != 0:
        raise np.linalg.LinAlgError(f"matrix is singular (LAPACK info {info})")
    return inv


def check_choice(what: str, value: str, choices) -> str:
    """``value`` if it is one of ``choices``, else a ValueError listing them."""
    choices = list(choices)
    if value not in choices:
        raise ValueError(f"unknown {what} {value!r}; valid: {choices}")
    return value
