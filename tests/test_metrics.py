"""The reconstruction metrics on constructed cases with known answers."""

import math

import numpy as np
import pytest

from pz.geometry import planar_pose
from pz.metrics import auc, completeness_cm, coverage, coverage_bounded, reconstruction_scores, to_truth_frame

R = 0.3  # sphere radius, m
N = 20_000


def _sphere(radius: float = R, n: int = N) -> np.ndarray:
    """Fibonacci points on a sphere: spacing about sqrt(4 pi r^2 / n) = 0.75 cm at these sizes."""
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = math.pi * (1 + 5 ** 0.5) * i
    r = np.sqrt(1 - z * z)
    return radius * np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


GT = _sphere()
SPACING = math.sqrt(4 * math.pi * R * R / N)


def test_the_ground_truth_itself_is_full_coverage_and_zero_completeness():
    assert coverage(GT, GT) == 100.0
    assert completeness_cm(GT, GT) == 0.0


def test_the_surface_moved_2cm_off_along_its_normals_covers_nothing_and_is_2cm_away():
    rec = _sphere(R + 0.02)
    assert coverage(GT, rec) == 0.0
    # every GT point is at least 2 cm from the larger sphere, and within half a sample spacing more
    assert 2.0 <= completeness_cm(GT, rec) <= 100 * math.hypot(0.02, SPACING)


def test_half_of_the_ground_truth_covers_about_half():
    rec = GT[GT[:, 2] > 0]
    # the lower half's band within tau of the rim is tau / (2 R) of the sphere's area
    cov = coverage(GT, rec)
    assert 49.0 <= cov <= 50.0 + 100 * 0.01 / (2 * R) + 1.0


def test_the_bounded_search_gives_the_same_coverage_as_the_full_one():
    rng = np.random.default_rng(0)
    for noise in (0.0, 0.004, 0.01, 0.05):
        rec = GT[: N // 3] + rng.normal(0, noise, (N // 3, 3))
        assert coverage_bounded(GT, rec) == coverage(GT, rec)
    assert coverage_bounded(GT, np.zeros((0, 3))) == coverage(GT, np.zeros((0, 3))) == 0.0


def test_the_frame_chain_returns_P_to_the_true_object_frame():
    T_world_true = planar_pose(2.0, -1.0, 0.7)
    X = planar_pose(0.1, 0.05, -0.4)  # O, chosen at the first detection, sits off the true frame
    T_world_O = T_world_true @ X
    P_O = to_truth_frame(GT, np.linalg.inv(X), np.eye(4))  # the GT expressed in O
    cov, comp = reconstruction_scores(P_O, T_world_O, T_world_true, GT)
    assert cov == 100.0 and comp < 1e-9


def test_a_wrong_initial_pose_lowers_coverage():
    T_world_true = planar_pose(2.0, -1.0, 0.7)
    T_world_O = T_world_true.copy()
    right = reconstruction_scores(GT, T_world_O, T_world_true, GT)[0]
    T_world_O[:3, 3] += [0.0, 0.0, 0.03]  # the estimate placed O 3 cm too high
    wrong, comp = reconstruction_scores(GT, T_world_O, T_world_true, GT)
    assert right == 100.0 and wrong < 50.0 and comp > 0.5


def test_auc_of_known_curves():
    assert auc([100.0] * 10) == 1.0
    assert auc([0.0] * 10) == 0.0
    assert auc(np.linspace(0, 100, 11)) == pytest.approx(0.5)
    assert auc([0.0, 50.0, 100.0]) == pytest.approx(0.5)  # (25 + 75) / (100 * 2)
    assert auc([100.0, 100.0], steps=3) == pytest.approx(0.75)  # zero after the curve ends


@pytest.mark.parametrize("curve,steps", [([50.0], None), ([50.0] * 4, 3), ([math.nan, 1.0], None),
                                          ([101.0, 1.0], None), ([-1.0, 1.0], None)])
def test_auc_refuses_curves_it_cannot_score(curve, steps):
    with pytest.raises(ValueError):
        auc(curve, steps)


def test_the_tracking_rmse_measures_the_estimate_against_the_true_motion_carried_into_O():
    from pz.metrics import tracking_rmse

    n, first = 10, 3
    true = np.stack([planar_pose(0.1 * k, 0.0, 0.05 * k) for k in range(n)])
    X = planar_pose(0.02, -0.01, 0.3, 0.4)  # O is not the true object frame
    est = np.full((n, 4, 4), np.nan)
    for k in range(first, n):
        est[k] = true[k] @ X
    assert tracking_rmse(est, true, first) == pytest.approx((0.0, 0.0), abs=1e-6)
    off = planar_pose(0.0, 0.01, np.radians(2.0))  # from the step after O was fixed: 1 cm and 2 deg off, in O
    est[first + 1:] = est[first + 1:] @ off
    rot, trans = tracking_rmse(est, true, first)
    share = (n - first - 1) / (n - first)  # the first step is exact
    assert rot == pytest.approx(2.0 * np.sqrt(share), rel=1e-6) and trans == pytest.approx(
        10.0 * np.sqrt(share), rel=1e-6
    )
    assert all(np.isnan(tracking_rmse(est, true, -1)))


def test_the_measurement_noise_is_the_error_against_the_truth_weighed_by_r():
    """Measurements off by a known right perturbation e give RMS |e| and mean e^T R^-1 e; the
    steps without a measurement (NaN) and before the first detection do not count."""
    import gtsam

    from pz.metrics import measurement_noise

    n, first = 8, 2
    true = np.stack([planar_pose(0.1 * k, 0.0, 0.05 * k) for k in range(n)])
    origin = true[first] @ planar_pose(0.02, -0.01, 0.3, 0.4)  # O at the first detection
    X = np.linalg.inv(true[first]) @ origin
    r = np.array([1e-3] * 3 + [4e-3] * 3)
    e = np.array([0.01, -0.02, 0.005, 0.004, 0.0, -0.003])  # rotation (rad), translation (m)
    meas = np.full((n, 4, 4), np.nan)
    for k in (3, 5, 6):
        meas[k] = (gtsam.Pose3(true[k] @ X).compose(gtsam.Pose3.Expmap(-e))).matrix()
    got = measurement_noise(meas, true, origin, first, r)
    assert got["meas_rmse_deg"] == pytest.approx(np.degrees(np.linalg.norm(e[:3])), rel=1e-6)
    assert got["meas_rmse_mm"] == pytest.approx(1e3 * np.linalg.norm(e[3:]), rel=1e-4)
    assert got["meas_nees"] == pytest.approx(float(np.sum(e ** 2 / r)), rel=1e-4)
    assert all(np.isnan(v) for v in measurement_noise(np.full((n, 4, 4), np.nan), true, origin, first, r).values())


def test_the_coverage_kept_up_to_date_equals_the_full_search_after_every_merge():
    """CoverageTracker against coverage_bounded after each of 40 merges of noisy partial views:
    new voxels, means that move, and O off the true frame. tau at two voxels keeps many GT points
    near the bound, where a shortcut would slip."""
    from pz.cloud import VoxelCloud
    from pz.metrics import CoverageTracker

    rng = np.random.default_rng(3)
    T_world_true = planar_pose(1.0, 0.5, 0.3)
    T_world_O = T_world_true @ planar_pose(0.004, -0.003, 0.02)
    gt_O = to_truth_frame(GT, T_world_true, T_world_O)  # GT as P's frame sees it
    cloud, tracker = VoxelCloud(0.005), CoverageTracker(GT, 0.01)
    seen = []
    for k in range(40):
        view = rng.normal(size=3)
        side = gt_O @ (view / np.linalg.norm(view)) > R * rng.uniform(0.5, 0.9)
        pts = gt_O[side] + rng.normal(0, rng.choice([0.001, 0.004, 0.008]), (int(side.sum()), 3))
        if k % 7 == 3:
            pts = np.zeros((0, 3))  # an empty merge leaves P as it was
        cloud.add(pts, np.zeros_like(pts))
        rec = to_truth_frame(cloud.points, T_world_O, T_world_true)
        full = coverage_bounded(GT, rec, 0.01)
        assert tracker.coverage(cloud, T_world_O, T_world_true) == full
        seen.append(full)
    assert 0 < seen[0] < seen[-1]
    # a new placement of O starts over and agrees again
    T_other = T_world_O @ planar_pose(0.01, 0.0, 0.0)
    assert tracker.coverage(cloud, T_other, T_world_true) == coverage_bounded(
        GT, to_truth_frame(cloud.points, T_other, T_world_true), 0.01)


def test_the_coverage_kept_up_to_date_follows_a_voxel_whose_mean_moves_away():
    """Two GT points each covered by a voxel (5 mm) whose mean a later merge pulls out of tau: the
    first had no other voxel near and is no longer covered; the second still has one, which did not
    change, 8 mm away. The tracker must give up the first and find the second's."""
    from pz.cloud import VoxelCloud
    from pz.metrics import CoverageTracker

    gt = np.array([[0.0, 0.0525, 0.001], [0.0, 0.1025, 0.0]])
    cloud, tracker, eye = VoxelCloud(0.005), CoverageTracker(gt, 0.01), np.eye(4)
    first = np.array([[0.006, 0.0525, 0.001], [0.006, 0.1025, 0.0], [-0.008, 0.1025, 0.0]])
    cloud.add(first, np.zeros((3, 3)))
    assert tracker.coverage(cloud, eye, eye) == coverage_bounded(gt, cloud.points) == 100.0
    pull = np.repeat([[0.0099, 0.0549, 0.0049], [0.0099, 0.1049, 0.0049]], 10, axis=0)  # the same two voxels
    cloud.add(pull, np.zeros_like(pull))
    assert tracker.coverage(cloud, eye, eye) == coverage_bounded(gt, cloud.points) == 50.0
