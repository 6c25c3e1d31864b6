"""Perception and the object point cloud: detections, the first object frame, voxel means."""

import numpy as np
import pytest

from pz.cloud import VoxelCloud, neighbour_offsets, voxel_keys
from pz.perception import PerceptionConfig, backproject, detect, initial_object_pose

K = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])


def _frame(depth_value=2.0, mask_box=(10, 40, 8, 40)):
    H, W = 48, 64
    rgb = np.random.default_rng(0).integers(0, 255, (H, W, 3), dtype=np.uint8)
    depth = np.full((H, W), depth_value, np.float32)
    mask = np.zeros((H, W), bool)
    c0, c1, r0, r1 = mask_box
    mask[r0:r1, c0:c1] = True
    return rgb, depth, mask


def test_empty_mask_is_no_detection():
    rgb, depth, mask = _frame()
    assert detect(rgb, depth, np.zeros_like(mask), K) is None


def test_nan_or_zero_depth_is_no_detection():
    rgb, depth, mask = _frame()
    assert detect(rgb, np.full_like(depth, np.nan), mask, K) is None
    assert detect(rgb, np.zeros_like(depth), mask, K) is None


def test_tiny_mask_is_no_detection():
    rgb, depth, mask = _frame(mask_box=(10, 14, 10, 14))
    assert detect(rgb, depth, mask, K, PerceptionConfig(min_points=300)) is None


def test_partly_invalid_depth_keeps_only_valid_pixels():
    rgb, depth, mask = _frame()
    depth[20:30, :] = np.nan
    depth[8:12, :] = 0.0
    det = detect(rgb, depth, mask, K, PerceptionConfig(min_points=50, erode_px=0))
    want = mask & np.isfinite(depth) & (depth > 0)
    assert len(det) == want.sum()
    assert np.isfinite(det.points_cam).all()
    u, v = det.uv[:, 0], det.uv[:, 1]
    assert want[v, u].all()
    assert np.allclose(det.colors, rgb[v, u] / 255.0)


def test_backprojection_reprojects_to_its_pixel():
    rng = np.random.default_rng(1)
    uv = np.stack([rng.integers(0, 64, 30), rng.integers(0, 48, 30)], 1)
    depth = rng.uniform(0.5, 4.0, (48, 64)).astype(np.float32)
    p = backproject(depth, K, uv)
    proj = (p / p[:, 2:]) @ K.T
    assert np.allclose(proj[:, :2], uv, atol=1e-9)
    assert np.allclose(p[:, 2], depth[uv[:, 1], uv[:, 0]])


def test_mismatched_sizes_are_an_error():
    rgb, depth, mask = _frame()
    with pytest.raises(ValueError, match="disagree"):
        detect(rgb, depth[:-1], mask, K)


def test_initial_pose_is_upright_along_the_long_axis_at_the_centroid():
    rng = np.random.default_rng(2)
    yaw = 0.7
    local = rng.uniform([-0.6, -0.15, 0.0], [0.6, 0.15, 0.5], (4000, 3))  # long along local x
    R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
    p = local @ R.T + [2.0, -1.0, 0.0]
    T = initial_object_pose(p)
    assert np.allclose(T[:3, 2], [0, 0, 1])
    assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-12)
    assert np.linalg.det(T[:3, :3]) == pytest.approx(1.0)
    assert np.allclose(T[:3, 3], p.mean(0))
    assert abs(abs(T[:3, 0] @ R[:, 0]) - 1) < 1e-3  # x along the long axis (either sign)


def test_voxel_cloud_holds_the_mean_of_each_voxel():
    rng = np.random.default_rng(3)
    v = 0.05
    pts = rng.uniform(-0.3, 0.3, (5000, 3))
    cols = rng.uniform(0, 1, (5000, 3))
    c = VoxelCloud(v)
    c.add(pts[:2000], cols[:2000])
    c.add(pts[2000:], cols[2000:])  # merged in two batches: same as one
    idx = np.floor(pts / v).astype(int)
    keys, inv = np.unique(idx, axis=0, return_inverse=True)
    inv = inv.ravel()
    want_p = np.stack([np.bincount(inv, pts[:, i]) for i in range(3)], 1) / np.bincount(inv)[:, None]
    want_c = np.stack([np.bincount(inv, cols[:, i]) for i in range(3)], 1) / np.bincount(inv)[:, None]
    assert len(c) == len(keys)
    got = {tuple(np.floor(p / v).astype(int)): (p, col) for p, col in zip(c.points, c.colors)}
    for k, wp, wc in zip(map(tuple, keys), want_p, want_c):
        assert np.allclose(got[k][0], wp) and np.allclose(got[k][1], wc, atol=1e-6)
    assert c.counts.sum() == 5000


def test_voxel_cloud_memory_is_bounded_by_the_surface():
    rng = np.random.default_rng(4)
    c = VoxelCloud(0.01)
    for _ in range(20):  # the same surface seen again and again
        p = rng.uniform(0, 0.2, (3000, 3))
        p[:, 2] = 0.0
        c.add(p, np.zeros_like(p))
    assert len(c) <= 21 * 21


def test_voxel_cloud_rejects_nan():
    with pytest.raises(ValueError):
        VoxelCloud().add(np.array([[0.0, np.nan, 0.0]]), np.zeros((1, 3)))


def test_neighbour_key_offsets_name_the_27_surrounding_voxels():
    voxel = 0.03
    p = np.array([[0.412, -1.27, 0.05]])
    d = np.array([-1, 0, 1]) * voxel
    shifted = p + np.stack(np.meshgrid(d, d, d, indexing="ij"), -1).reshape(-1, 3)
    assert np.array_equal(np.sort(voxel_keys(p, voxel)[0] + neighbour_offsets()), np.sort(voxel_keys(shifted, voxel)))
