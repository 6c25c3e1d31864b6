"""Estimators of the target's motion and the gates that read them.

``make_estimator(cfg)`` builds the configured estimator (``ekf``: the paper's Lie EKF on
SE(3) x R^6; ``fixed_lag``: a gtsam iSAM2 fixed-lag smoother over the same model);
``ModeGate`` turns their U and NIS into the Tracking / Mapping decision.
"""

from __future__ import annotations

import dataclasses

from pz.config import checked

from .base import Estimator, Forecast, Innovation, ModelConfig, ObjectState, check_choice
from .fixed_lag import FixedLagConfig, FixedLagSmoother
from .gates import GateConfig, GateReading, ModeGate
from .lie_ekf import EKFConfig, LieEKF

ESTIMATORS = {"ekf": (LieEKF, "ekf"), "fixed_lag": (FixedLagSmoother, "fixed_lag")}


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class EstimatorConfig:
    """Which estimator runs, each one's own settings, and the gate."""

    kind: str = "ekf"  # ekf or fixed_lag
    ekf: EKFConfig = EKFConfig()
    fixed_lag: FixedLagConfig = FixedLagConfig()
    gate: GateConfig = GateConfig()

    def __post_init__(self):
        check_choice("estimator", self.kind, ESTIMATORS)


def make_estimator(cfg: EstimatorConfig = EstimatorConfig()) -> Estimator:
    """The estimator named by ``cfg.kind``, built from its own sub-config."""
    check_choice("estimator", cfg.kind, ESTIMATORS)
    cls, field = ESTIMATORS[cfg.kind]
    return cls(getattr(cfg, field))


__all__ = [
    "Estimator", "Forecast", "Innovation", "ModelConfig", "ObjectState", "FixedLagConfig", "FixedLagSmoother",
    "GateConfig", "GateReading", "ModeGate", "EKFConfig", "LieEKF", "EstimatorConfig", "make_estimator",
    "ESTIMATORS",
]
