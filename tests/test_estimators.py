"""graphs/: Jacobians against numerical derivatives, filter consistency, gtsam agreement, gates."""

import math

import gtsam
import numpy as np
import pytest
from scipy.stats import chi2

from graphs import EKFConfig, EstimatorConfig, FixedLagConfig, GateConfig, LieEKF, ModeGate, ModelConfig, make_estimator
from graphs.fixed_lag import FixedLagSmoother
from graphs.model import motion_error, propagate, to_pose
from pz.config import ConfigError, from_mapping

RNG_SEED = 20261213


def _random_pose(rng, scale=1.0):
    return gtsam.Pose3.Expmap(rng.normal(0, scale, 6))


def _num_jac(f, x0, h=1e-6):
    """Central-difference Jacobian of f: R^n -> R^m at x0."""
    cols = []
    for i in range(len(x0)):
        d = np.zeros(len(x0))
        d[i] = h
        cols.append((f(x0 + d) - f(x0 - d)) / (2 * h))
    return np.stack(cols, 1)


def _rel(A, B):
    return np.abs(A - B).max() / max(np.abs(B).max(), 1e-12)


def test_motion_model_jacobian_matches_numerical_derivative():
    rng = np.random.default_rng(RNG_SEED)
    for _ in range(5):
        T, w, dt = _random_pose(rng), rng.normal(0, 0.3, 6), float(rng.uniform(0.5, 2.0))
        T_next, F = propagate(T, w, dt)

        def f(dx):
            Tp, _ = propagate(T.compose(gtsam.Pose3.Expmap(dx[:6])), w + dx[6:], dt)
            return np.concatenate([gtsam.Pose3.Logmap(T_next.between(Tp)), dx[6:]])

        assert _rel(F, _num_jac(f, np.zeros(12))) <= 1e-6


def test_smoother_motion_factor_jacobians_match_numerical_derivatives():
    rng = np.random.default_rng(RNG_SEED + 1)
    for _ in range(5):
        T1, w1, dt = _random_pose(rng), rng.normal(0, 0.3, 6), 1.0
        T2 = propagate(T1, w1, dt)[0].compose(_random_pose(rng, 0.05))
        _, (J1, Jw, J2) = motion_error(T1, w1, T2, dt, jacobians=True)
        n1 = _num_jac(lambda d: motion_error(T1.compose(gtsam.Pose3.Expmap(d)), w1, T2, dt), np.zeros(6))
        nw = _num_jac(lambda d: motion_error(T1, w1 + d, T2, dt), np.zeros(6))
        n2 = _num_jac(lambda d: motion_error(T1, w1, T2.compose(gtsam.Pose3.Expmap(d)), dt), np.zeros(6))
        assert _rel(J1, n1) <= 1e-6 and _rel(Jw, nw) <= 1e-6 and _rel(J2, n2) <= 1e-6


def _simulate(rng, model: ModelConfig, steps: int, P0: np.ndarray, w_hat0: np.ndarray):
    """Truth drawn from the prior and from Q, measurements from R (all in the model's own terms)."""
    T = to_pose(np.eye(4)).compose(gtsam.Pose3.Expmap(rng.multivariate_normal(np.zeros(6), P0[:6, :6])))
    w = w_hat0 + rng.multivariate_normal(np.zeros(6), P0[6:, 6:])
    truth, meas = [], []
    for _ in range(steps):
        T, _ = propagate(T, w, model.dt)
        n = rng.multivariate_normal(np.zeros(12), model.Q)
        T = T.compose(gtsam.Pose3.Expmap(n[:6]))
        w = w + n[6:]
        truth.append((T, w.copy()))
        meas.append(T.compose(gtsam.Pose3.Expmap(rng.multivariate_normal(np.zeros(6), model.R))).matrix())
    return truth, meas


@pytest.mark.parametrize("kind", ["ekf", "fixed_lag"])
def test_filter_is_consistent_nees_and_nis_within_chi_square_bounds(kind):
    """Average NEES (12 dof) and NIS (6 dof) of M independent runs at their last step lie in the
    two-sided 95 % bounds chi2.ppf([0.025, 0.975], M dof) / M."""
    model = ModelConfig()
    P0 = np.diag([1e-2] * 6 + [1e-3] * 6)
    w_hat0 = np.array([0.0, 0.0, 0.08, 0.05, 0.0, 0.0])
    rng = np.random.default_rng(RNG_SEED + 2)
    runs, steps = 100, 30
    nees, nis = [], []
    for _ in range(runs):
        truth, meas = _simulate(rng, model, steps, P0, w_hat0)
        est = make_estimator(
            EstimatorConfig(kind=kind, ekf=EKFConfig(model=model), fixed_lag=FixedLagConfig(model=model))
        )
        est.initialise(np.eye(4), w_hat0, P0)
        for z in meas:
            est.predict()
            inn = est.update(z)
        s = est.state()
        T_true, w_true = truth[-1]
        e = np.concatenate([gtsam.Pose3.Logmap(to_pose(s.T_world_obj).between(T_true)), w_true - s.twist])
        nees.append(e @ np.linalg.solve(s.P, e))
        nis.append(inn.nis)
    for values, dof in ((nees, 12), (nis, 6)):
        lo, hi = chi2.ppf([0.025, 0.975], dof * runs) / runs
        assert lo <= np.mean(values) <= hi, (kind, dof, np.mean(values), lo, hi)


def test_ekf_pose_matches_gtsam_lie_group_ekf_on_a_known_twist():
    rng = np.random.default_rng(RNG_SEED + 3)
    w = np.array([0.02, -0.01, 0.1, 0.05, 0.01, 0.0])
    model = ModelConfig(q_twist=(0.0,) * 6)
    P0 = np.zeros((12, 12))
    P0[:6, :6] = np.diag([0.01] * 6)  # the twist is known: no variance, no process noise
    ours = LieEKF(EKFConfig(model=model))
    ours.initialise(np.eye(4), w, P0)
    ref = gtsam.LieGroupEKFPose3(gtsam.Pose3(), P0[:6, :6])
    Q6, R = model.Q[:6, :6], model.R
    T = gtsam.Pose3()
    for _ in range(50):
        T = propagate(T, w, 1.0)[0]
        z = T.compose(gtsam.Pose3.Expmap(rng.normal(0, 0.03, 6)))
        ours.predict()
        ours.update(z.matrix())
        X_next, F = propagate(ref.state(), w, 1.0)
        ref.predict(X_next, F[:6, :6], Q6)
        y = gtsam.Pose3.Logmap(ref.state().between(z))
        ref.updateWithVector(np.zeros(6), np.eye(6), y, R, False)
        assert np.abs(ours.state().T_world_obj - ref.state().matrix()).max() <= 1e-9
        assert np.abs(ours.state().P[:6, :6] - ref.covariance()).max() <= 1e-9


def _noisy_track(rng, w, steps, sigma=0.02):
    T = gtsam.Pose3()
    out = []
    for _ in range(steps):
        T = propagate(T, w, 1.0)[0]
        out.append((T, T.compose(gtsam.Pose3.Expmap(rng.normal(0, sigma, 6))).matrix()))
    return out


def test_smoother_newest_state_agrees_with_ekf_and_lagged_states_are_more_accurate():
    rng = np.random.default_rng(RNG_SEED + 4)
    track = _noisy_track(rng, np.array([0.0, 0.0, 0.05, 0.05, 0.0, 0.0]), 80)
    ekf, fls = LieEKF(), FixedLagSmoother(FixedLagConfig(lag_steps=10))
    for est in (ekf, fls):
        est.initialise(track[0][1])
    filtered, gaps = {}, []
    for k, (_, z) in enumerate(track[1:], start=1):
        for est in (ekf, fls):
            est.predict()
            est.update(z)
        filtered[k] = ekf.state().T_world_obj
        gaps.append(np.linalg.norm(ekf.state().T_world_obj[:3, 3] - fls.state().T_world_obj[:3, 3]))
    assert max(gaps[10:]) < 0.005  # a few mm once both have settled
    # positions 5..10 steps back, smoothed (seen from the end) vs filtered (at their time)
    smoothed = fls.smoothed_poses()
    ks = [k for k in smoothed if k <= len(track) - 6]
    err_s = [np.linalg.norm(smoothed[k][:3, 3] - track[k][0].translation()) for k in ks]
    err_f = [np.linalg.norm(filtered[k][:3, 3] - track[k][0].translation()) for k in ks]
    assert np.mean(err_s) < np.mean(err_f)


@pytest.mark.parametrize("kind", ["ekf", "fixed_lag"])
def test_nis_rises_and_the_gate_leaves_mapping_after_an_abrupt_reversal(kind):
    rng = np.random.default_rng(RNG_SEED + 5)
    model = ModelConfig(r=(1e-5,) * 6)  # measurements as accurate as the paper's ICP
    est = make_estimator(EstimatorConfig(kind=kind, ekf=EKFConfig(model=model), fixed_lag=FixedLagConfig(model=model)))
    gate = ModeGate(GateConfig())
    w = np.array([0.0, 0.0, 0.0, 0.05, 0.0, 0.0])
    T = gtsam.Pose3()
    est.initialise(T.matrix())
    modes, nis = [], []
    for k in range(80):
        if k == 50:
            w = -w  # the object reverses
        T = propagate(T, w, 1.0)[0]
        est.predict()
        inn = est.update(T.compose(gtsam.Pose3.Expmap(rng.normal(0, 0.002, 6))).matrix())
        modes.append(gate.step(est.state().uncertainty, inn.nis).mapping)
        nis.append(inn.nis)
    assert modes[49], "confident before the reversal"
    assert max(nis[50:54]) > 10 * max(nis[40:50])
    assert not all(modes[50:60]), "the gate left Mapping Mode within 10 steps of the reversal"


def test_prediction_only_steps_grow_the_uncertainty():
    for kind in ("ekf", "fixed_lag"):
        est = make_estimator(EstimatorConfig(kind=kind))
        est.initialise(np.eye(4), P0=np.eye(12) * 1e-3)
        us = [est.state().uncertainty]
        for _ in range(5):
            est.predict()
            us.append(est.state().uncertainty)
        assert all(b > a for a, b in zip(us, us[1:])), kind


@pytest.mark.parametrize("kind", ["ekf", "fixed_lag"])
def test_gross_outlier_is_flagged_and_rejected_without_corrupting_the_state(kind):
    model = ModelConfig(reject_outliers=True)
    est = make_estimator(EstimatorConfig(kind=kind, ekf=EKFConfig(model=model), fixed_lag=FixedLagConfig(model=model)))
    rng = np.random.default_rng(RNG_SEED + 6)
    track = _noisy_track(rng, np.array([0, 0, 0.05, 0.05, 0, 0.0]), 30, sigma=0.01)
    est.initialise(track[0][1], P0=np.eye(12) * 1e-2)
    for _, z in track[1:20]:
        est.predict()
        est.update(z)
    est.predict()
    before = est.state()
    wrong = track[20][1] @ gtsam.Pose3(gtsam.Rot3.Rz(math.pi / 2), np.array([1.0, 0, 0])).matrix()
    inn = est.update(wrong)
    assert inn.outlier and not inn.accepted
    after = est.state()
    assert np.allclose(after.T_world_obj, before.T_world_obj, atol=1e-9)
    assert np.allclose(after.twist, before.twist, atol=1e-9)
    # without rejection the same measurement is flagged but used
    flagged = make_estimator(EstimatorConfig(kind=kind))
    flagged.initialise(track[0][1], P0=np.eye(12) * 1e-2)
    flagged.predict()
    assert flagged.update(wrong).outlier


def test_gate_rules_follow_their_definitions():
    g = ModeGate(GateConfig(n_s=4))
    readings = [g.step(0.05, 0.1) for _ in range(4)]
    assert [r.mapping for r in readings] == [False, False, False, True] and readings[-1].switched
    assert not g.step(0.05, None).switched  # a missing measurement alone does not leave
    for _ in range(3):
        assert g.step(0.05, 0.9).mapping
    assert not g.step(0.05, 0.9).mapping
    cal = ModeGate(GateConfig(rule="calibrated", level=0.95))
    assert cal.bound == pytest.approx(12.5916, abs=1e-3)
    assert [cal.step(0.05, 5.0).mapping for _ in range(4)][-1]


def test_unknown_estimator_or_key_is_a_clear_error():
    with pytest.raises(ValueError, match="fixed_lag"):
        EstimatorConfig(kind="ukf")
    with pytest.raises(ConfigError, match="lag_steps"):
        from_mapping(EstimatorConfig, {"kind": "fixed_lag", "fixed_lag": {"lag": 5}})
    with pytest.raises(ValueError, match="huber"):
        FixedLagConfig(robust="tukey")
    cfg = from_mapping(EstimatorConfig, {"kind": "fixed_lag", "fixed_lag": {"lag_steps": 5, "robust": "huber"}})
    assert isinstance(make_estimator(cfg), FixedLagSmoother) and cfg.fixed_lag.lag_steps == 5


def test_paper_nis_threshold_is_rarely_met_when_r_is_honest():
    """The numbers docs/estimators.md gives: NIS ~ chi2(6) when R matches the noise."""
    p = chi2.cdf(0.5, 6)
    assert 0.001 < p < 0.003
    assert p**4 < 1e-10


def test_custom_motion_factor_linearises_to_the_analytic_jacobians():
    """The factor inside the graph: its whitened Jacobian blocks are Q^-1/2 times ours."""
    from functools import partial

    from graphs.fixed_lag import _motion_factor_error
    from graphs.keys import W, X

    rng = np.random.default_rng(RNG_SEED + 7)
    q = np.array([1e-4] * 6)
    factor = gtsam.CustomFactor(gtsam.noiseModel.Diagonal.Variances(q), [X(0), W(0), X(1)],
                                partial(_motion_factor_error, 1.0))
    T1, w1 = _random_pose(rng), rng.normal(0, 0.2, 6)
    T2 = propagate(T1, w1, 1.0)[0].compose(_random_pose(rng, 0.02))
    values = gtsam.Values()
    values.insert(X(0), T1)
    values.insert(W(0), w1)
    values.insert(X(1), T2)
    e, (J1, Jw, J2) = motion_error(T1, w1, T2, 1.0, jacobians=True)
    lin = factor.linearize(values)
    A = lin.getA()
    white = np.diag(1 / np.sqrt(q))
    assert _rel(A, white @ np.hstack([J1, Jw, J2])) <= 1e-9
    assert factor.error(values) == pytest.approx(0.5 * float(e @ (e / q)), rel=1e-9)


def test_robust_kernel_limits_the_pull_of_an_outlier():
    rng = np.random.default_rng(RNG_SEED + 8)
    track = _noisy_track(rng, np.array([0, 0, 0.05, 0.05, 0, 0.0]), 25, sigma=0.01)
    errors = {}
    for robust in ("none", "huber"):
        est = FixedLagSmoother(FixedLagConfig(robust=robust))
        est.initialise(track[0][1], P0=np.eye(12) * 1e-2)
        for k, (_, z) in enumerate(track[1:], start=1):
            est.predict()
            if k == 20:
                z = z @ gtsam.Pose3(gtsam.Rot3(), np.array([0.5, 0, 0])).matrix()
            est.update(z)
        errors[robust] = np.linalg.norm(est.state().T_world_obj[:3, 3] - track[-1][0].translation())
    assert errors["huber"] < errors["none"]
