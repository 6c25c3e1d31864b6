"""A lost track's hypotheses (pz.registration.reacquire): the free-space test on exact renders of
the irregular prism in front of a wall accepts the true pose and refuses P placed in empty space
or hidden behind the wall; the distance grid equals exact nearest-point distances
to within its voxel; a lost frame of a seen side is registered at the true pose and one of an
unseen side is refused, never registered wrongly."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from pz.config import ConfigError
from pz.geometry import pose_error
from pz.mapper import MapperConfig, ObjectMapper
from pz.registration.reacquire import (
    DistanceGrid,
    FrameView,
    HypothesesConfig,
    VerificationConfig,
    free_space,
    rot_z,
    smallest_depth,
)
from tests.test_acceptance import CENTRE, FIRST, SIZE, K, _view

WALL = 0.8  # m behind the prism's centre, facing the camera


def _with_wall(azimuth_deg: float):
    """The prism's view with a wall behind it (grey, no pattern) filling the rest of the image."""
    rgb, depth, mask, T, _ = _view(azimuth_deg)
    a = np.radians(azimuth_deg)
    n = np.array([np.cos(a), np.sin(a), 0.0])  # from the prism towards the camera
    v, u = np.mgrid[0:SIZE, 0:SIZE]
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones((SIZE, SIZE))], -1) @ T[:3, :3].T
    eye = T[:3, 3]
    t = (n @ (CENTRE - WALL * n) - eye @ n) / (d @ n)  # the ray's z-depth to the plane
    wall = ~mask
    depth = np.where(wall, t, depth).astype(np.float32)
    rgb = rgb.copy()
    rgb[wall] = 90
    return rgb, depth, mask, T


def _started() -> ObjectMapper:
    m = ObjectMapper(MapperConfig(gaussian_model=False, recovery="hypotheses"))
    rgb, depth, mask, T, _ = FIRST
    assert m.step(0, rgb, depth, mask, K, T).initialised
    return m


def _verdict(m: ObjectMapper, T_world_obj: np.ndarray, azimuth_deg: float = 20.0, **settings):
    rgb, depth, mask, T = _with_wall(azimuth_deg)
    cfg = VerificationConfig(**settings)
    view = FrameView(depth=depth, K=K)
    return free_space(m.cloud.points, np.linalg.inv(T_world_obj) @ T, view, smallest_depth(view, cfg.border_px), mask,
                      cfg)


def _moved(T: np.ndarray, yaw_deg: float = 0.0, shift=(0.0, 0.0, 0.0)) -> np.ndarray:
    """O's pose turned about the prism's vertical axis and shifted (world metres)."""
    out = T.copy()
    R = rot_z(np.radians(yaw_deg))
    c = CENTRE
    out[:3, :3] = R @ T[:3, :3]
    out[:3, 3] = R @ (T[:3, 3] - c) + c + np.asarray(shift)
    return out


def test_the_true_pose_is_consistent_with_the_free_space_it_sees():
    m = _started()
    v = _verdict(m, m.T_world_origin)
    assert v.testable >= 300 and v.violation_share <= 0.02


def test_p_placed_in_front_of_the_wall_beside_the_object_violates_free_space():
    m = _started()
    v = _verdict(m, _moved(m.T_world_origin, shift=(0.0, 0.0, 0.25)))  # lifted 25 cm into the air
    assert v.violation_share > VerificationConfig().max_violations


def test_p_hidden_behind_the_wall_is_unverifiable_not_consistent():
    m = _started()
    v = _verdict(m, _moved(m.T_world_origin, shift=(-2.0 * WALL * np.cos(np.radians(20.0)),
                                                    -2.0 * WALL * np.sin(np.radians(20.0)), 0.0)))
    assert v.testable < VerificationConfig().min_testable


def test_the_distance_grid_equals_the_exact_distance_to_within_its_voxel():
    m = _started()
    P = m.cloud.points
    grid = DistanceGrid(P, voxel=0.005)
    rng = np.random.default_rng(3)
    q = P.mean(0) + rng.uniform(-0.3, 0.3, (2000, 3))
    exact, _ = cKDTree(P).query(q)
    got = grid(q)
    inside = np.isfinite(got)
    assert inside.mean() > 0.5
    np.testing.assert_array_less(np.abs(got[inside] - exact[inside]), 0.005 * np.sqrt(3) + 1e-9)


@pytest.mark.parametrize("azimuth", [30.0, 60.0])
def test_a_lost_frame_of_a_seen_side_is_registered_at_the_true_pose(azimuth):
    m = _started()
    rgb, depth, mask, T = _with_wall(azimuth)
    s = m.step(20, rgb, depth, mask, K, T)  # 20 steps after the last measurement, no prediction: lost
    assert s.T_world_obj is not None, s.registration.decision.detail
    deg, mm = pose_error(s.T_world_obj, m.T_world_origin)
    assert deg < 1.0 and mm < 10.0 and s.registration.decision.source == "hypotheses"


@pytest.mark.parametrize("azimuth", [150.0, 200.0])
def test_a_lost_frame_of_an_unseen_side_is_refused_not_registered_wrongly(azimuth):
    m = _started()
    rgb, depth, mask, T = _with_wall(azimuth)
    s = m.step(20, rgb, depth, mask, K, T)
    if s.T_world_obj is not None:  # registered: then it must be right
        deg, mm = pose_error(s.T_world_obj, m.T_world_origin)
        assert deg < 5.0 and mm < 20.0
    else:
        assert s.registration.decision.refusal in ("free_space", "unverifiable", "ambiguous", "rmse")


def test_out_of_range_settings_are_refused():
    with pytest.raises(ConfigError, match=r"HypothesesConfig\.yaw_step_deg must be in \(0, 360\]"):
        HypothesesConfig(yaw_step_deg=0)
    with pytest.raises(ConfigError, match=r"VerificationConfig\.max_violations must be in \[0, 1\)"):
        VerificationConfig(max_violations=1.5)
    with pytest.raises(ConfigError, match="recovery"):
        MapperConfig(recovery="pray")


def test_the_batched_free_space_test_equals_the_single_pose_one():
    from pz.registration.reacquire import free_space_many

    m = _started()
    rgb, depth, mask, T = _with_wall(20.0)
    cfg = VerificationConfig()
    view = FrameView(depth=depth, K=K)
    near = smallest_depth(view, cfg.border_px)
    P = m.cloud.points
    poses = [_moved(m.T_world_origin, yaw, shift) for yaw, shift in
             ((0.0, (0, 0, 0)), (40.0, (0.05, 0, 0)), (120.0, (0, 0.1, 0.2)), (200.0, (-0.3, 0.1, 0)))]
    batched = np.stack([P @ Tw[:3, :3].T + Tw[:3, 3] for Tw in poses])
    e, v = free_space_many(batched, T, view, near, mask, cfg.margin)
    for i, Tw in enumerate(poses):
        one = free_space(P, np.linalg.inv(Tw) @ T, view, near, mask, cfg)
        assert (e[i], v[i]) == (one.evidence, one.violations)


def test_the_distance_grid_of_a_widely_spread_p_stays_small():
    P = np.array([[0.0, 0.0, 0.0], [5.0, 5.0, 2.0]])  # a copy merged 7 m off
    grid = DistanceGrid(P)
    assert grid.d.size <= 2_100_000 and grid(np.array([[0.0, 0.0, 0.0]]))[0] <= grid.voxel * np.sqrt(3)


def test_the_reverse_test_finds_frame_points_an_earlier_view_saw_through():
    from pz.registration.reacquire import PastView, seen_through

    m = _started()  # O: the prism's pose (static); the earlier view from azimuth 0 with its wall
    _, depth0, _, T0 = _with_wall(0.0)
    past = [PastView(T_obj_cam=np.linalg.inv(m.T_world_origin) @ T0, K=K, d_near=smallest_depth(
        FrameView(depth=depth0, K=K), VerificationConfig().border_px))]
    _, depth, mask, T = _with_wall(40.0)
    v, u = np.nonzero(mask)
    z = depth[v, u].astype(np.float64)
    cam = np.stack([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z], 1)

    def placed(T_world_obj):
        T_obj_cam = np.linalg.inv(T_world_obj) @ T
        return cam @ T_obj_cam[:3, :3].T + T_obj_cam[:3, 3]

    covered, through = seen_through(placed(m.T_world_origin), past, 0.02)
    assert covered > 0.5 * len(cam) and through <= 0.02 * covered  # the truth: nothing seen through
    covered, through = seen_through(placed(_moved(m.T_world_origin, shift=(0.0, 0.0, 0.25))), past, 0.02)
    assert through > 0.3 * covered  # lifted into the air the first view saw empty
