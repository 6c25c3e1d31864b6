"""Estimators of the target's motion (Lie EKF on SE(3) x R^6, fixed-lag smoother) and their gates."""
