"""Exports: the point-cloud PLY round-trips through Open3D, and the COLMAP model of synthetic
keyframes reads back with the poses, intrinsics and observations it was given."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

import render
from pz import export
from pz.keyframes import Keyframe

W, H = 40, 30
PLANE_Z = 0.01  # the textured plane z = PLANE_Z of O, mid-voxel for the voxel sizes used here
HALF = (0.3, 0.2)  # its half extents in x and y, metres


def look_at(eye, target=(0.0, 0.0, PLANE_Z)) -> np.ndarray:
    """T_obj_cam of a camera at ``eye`` looking at ``target`` (x right, y down, z forward)."""
    eye = np.asarray(eye, np.float64)
    z = np.asarray(target, np.float64) - eye
    z /= np.linalg.norm(z)
    x = np.cross([0.0, 1.0, 0.0], z)
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = eye
    return T


def intrinsics(f: float) -> np.ndarray:
    """K with pixel centres at integer coordinates: the image centre is at ((W-1)/2, (H-1)/2)."""
    return np.array([[f, 0.0, (W - 1) / 2], [0.0, f, (H - 1) / 2], [0.0, 0.0, 1.0]])


def plane_keyframe(step: int, T_obj_cam: np.ndarray, K: np.ndarray, texture: np.ndarray) -> Keyframe:
    """A keyframe of the textured plane: ray-cast depth, then points back-projected from it with K."""
    u, v = np.meshgrid(np.arange(W), np.arange(H))
    rays_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, float)], -1)
    rays_obj = rays_cam @ T_obj_cam[:3, :3].T
    s = (PLANE_Z - T_obj_cam[2, 3]) / rays_obj[..., 2]  # z-depth, as the camera rays have z = 1
    hit = T_obj_cam[:3, 3] + s[..., None] * rays_obj
    mask = (s > 0) & (np.abs(hit[..., 0]) < HALF[0]) & (np.abs(hit[..., 1]) < HALF[1])
    depth = np.where(mask, s, 0.0).astype(np.float32)
    cells = np.floor((hit[..., :2] + HALF) / 0.05).astype(int).clip(0, np.array(texture.shape[:2]) - 1)
    rgb = np.where(mask[..., None], texture[cells[..., 0], cells[..., 1]], 0).astype(np.uint8)

    uv = np.stack([u[mask], v[mask]], 1).astype(np.int32)
    z = depth[uv[:, 1], uv[:, 0]].astype(np.float64)
    p_cam = np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0] * z, (uv[:, 1] - K[1, 2]) / K[1, 1] * z, z], 1)
    points_obj = p_cam @ T_obj_cam[:3, :3].T + T_obj_cam[:3, 3]
    colors = rgb[uv[:, 1], uv[:, 0]].astype(np.float32) / 255.0
    return Keyframe(step=step, T_obj_cam=T_obj_cam, K=K, rgb=rgb, depth=depth, mask=mask, uv=uv,
                    points_obj=points_obj, colors=colors)


@pytest.fixture
def keyframes() -> list[Keyframe]:
    """Three views of the plane from about 1 m; the third camera has a different focal length."""
    rng = np.random.default_rng(0)
    texture = rng.integers(0, 256, size=(12, 8, 3), dtype=np.uint8)
    poses = [look_at((0.0, 0.0, 1.0)), look_at((0.3, 0.05, 0.95)), look_at((-0.2, 0.25, 0.9))]
    Ks = [intrinsics(40.0), intrinsics(40.0), intrinsics(44.0)]
    return [plane_keyframe(step, T, K, texture) for step, T, K in zip((3, 10, 17), poses, Ks)]


def test_point_cloud_ply_round_trips_through_open3d(tmp_path):
    import open3d as o3d

    rng = np.random.default_rng(1)
    points = rng.normal(size=(200, 3))
    colors = rng.uniform(size=(200, 3))
    path = export.save_point_cloud_ply(tmp_path / "sub" / "cloud.ply", points, colors)
    assert path.read_bytes().startswith(b"ply\nformat binary_little_endian 1.0\n")
    cloud = o3d.io.read_point_cloud(str(path))
    np.testing.assert_allclose(np.asarray(cloud.points), points, rtol=0, atol=1e-6 * np.abs(points).max())
    np.testing.assert_allclose(np.asarray(cloud.colors), colors, rtol=0, atol=1 / 255)

    bare = o3d.io.read_point_cloud(str(export.save_point_cloud_ply(tmp_path / "bare.ply", points)))
    assert len(bare.points) == 200 and not bare.has_colors()


@pytest.mark.parametrize("points, colors", [
    (np.array([[0.0, np.nan, 1.0]]), None),  # NaN
    (np.zeros((4, 2)), None),  # wrong width
    (np.zeros(3), None),  # not [N, 3]
    (np.zeros((0, 3)), None),  # nothing to write
    (np.zeros((4, 3)), np.zeros((3, 3))),  # colours of another length
    (np.zeros((4, 3)), np.full((4, 3), 2.0)),  # colours outside [0, 1]
    (np.zeros((4, 3)), np.full((4, 3), np.nan)),  # NaN colours
])
def test_point_cloud_ply_rejects_bad_input(tmp_path, points, colors):
    with pytest.raises(ValueError):
        export.save_point_cloud_ply(tmp_path / "bad.ply", points, colors)
    assert not (tmp_path / "bad.ply").exists()


def test_point_cloud_ply_rejects_other_suffix(tmp_path):
    with pytest.raises(ValueError, match=r"\.ply"):
        export.save_point_cloud_ply(tmp_path / "cloud.pcd", np.zeros((4, 3)))


def test_gaussians_ply_reads_back_with_render_load_ply(tmp_path):
    rng = np.random.default_rng(2)
    g = render.Gaussians(means=rng.normal(size=(5, 3)), quats=rng.normal(size=(5, 4)),
                         log_scales=rng.normal(size=(5, 3)), opacity_logits=rng.normal(size=5),
                         rgb=rng.uniform(size=(5, 3)))
    back = render.load_ply(export.save_gaussians_ply(tmp_path / "new" / "g.ply", g))
    np.testing.assert_allclose(back.means, g.means, atol=1e-6)
    np.testing.assert_allclose(back.rgb, g.rgb, atol=1e-6)


def test_colmap_export_reads_back_with_given_cameras_poses_and_observations(tmp_path, keyframes):
    import pycolmap

    voxel = 0.02
    sparse = export.export_colmap(tmp_path / "colmap", keyframes, voxel=voxel)
    assert sparse == tmp_path / "colmap" / "sparse" / "0"
    rec = pycolmap.Reconstruction(sparse)

    all_points = np.concatenate([kf.points_obj for kf in keyframes])
    assert rec.num_cameras() == 2  # the first two keyframes share K
    assert rec.num_images() == 3
    assert rec.num_points3D() == len(np.unique(np.floor(all_points / voxel).astype(np.int64), axis=0))

    by_name = {img.name: img for img in rec.images.values()}
    assert sorted(by_name) == ["kf_00003.png", "kf_00010.png", "kf_00017.png"]
    for kf in keyframes:
        image = by_name[f"kf_{kf.step:05d}.png"]
        cam = rec.cameras[image.camera_id]
        assert cam.model == pycolmap.CameraModelId.PINHOLE and (cam.width, cam.height) == (W, H)
        np.testing.assert_allclose(cam.params, [kf.K[0, 0], kf.K[1, 1], kf.K[0, 2] + 0.5, kf.K[1, 2] + 0.5])
        np.testing.assert_allclose(image.cam_from_world().matrix(), np.linalg.inv(kf.T_obj_cam)[:3], atol=1e-9)

        png = cv2.imread(str(tmp_path / "colmap" / "images" / image.name), cv2.IMREAD_COLOR)
        assert png is not None
        np.testing.assert_array_equal(png[..., ::-1], kf.rgb)  # PNG is lossless; stored BGR

    # A 3D point is the mean of its voxel's pixel points, so it lies within the voxel diagonal d
    # of the point of the pixel that observes it, at z-depth Z on that pixel's ray through
    # normalised coordinates (x, y). Moving a point by |delta| <= d moves its projection by at
    # most fx |delta| sqrt(1 + x^2) / (Z - d) in u, and likewise with fy, y in v.
    diag = np.sqrt(3.0) * voxel
    lengths = []
    for point in rec.points3D.values():
        image_ids = [el.image_id for el in point.track.elements]
        assert len(set(image_ids)) == len(image_ids)  # one observation per image per point
        lengths.append(len(image_ids))
        for el in point.track.elements:
            image = rec.images[el.image_id]
            kf = keyframes[[f"kf_{k.step:05d}.png" for k in keyframes].index(image.name)]
            observed = image.points2D[el.point2D_idx].xy
            u, v = observed - 0.5  # back to our pixel-centre convention: an integer pixel of the mask
            assert u == int(u) and v == int(v) and kf.mask[int(v), int(u)]
            pixel_point = kf.points_obj[np.flatnonzero((kf.uv[:, 0] == u) & (kf.uv[:, 1] == v))[0]]
            np.testing.assert_array_equal(np.floor(pixel_point / voxel), np.floor(point.xyz / voxel))

            fx, fy, cx, cy = kf.K[0, 0], kf.K[1, 1], kf.K[0, 2], kf.K[1, 2]
            Z = kf.depth[int(v), int(u)]
            x, y = (u - cx) / fx, (v - cy) / fy
            bound = diag / (Z - diag) * np.hypot(fx * np.sqrt(1 + x * x), fy * np.sqrt(1 + y * y))
            projected = image.project_point(point.xyz)
            assert projected is not None and np.linalg.norm(projected - observed) <= bound
    assert max(lengths) == 3  # views overlap, so voxels merge pixels of different images


def test_colmap_export_caps_observations_per_image(tmp_path, keyframes, monkeypatch):
    import pycolmap

    monkeypatch.setattr(export, "MAX_OBSERVATIONS_PER_IMAGE", 50)
    rec = pycolmap.Reconstruction(export.export_colmap(tmp_path, keyframes, voxel=0.02, write_images=False))
    assert all(0 < img.num_points2D() <= 50 for img in rec.images.values())
    assert rec.num_points3D() > 0
    assert not (tmp_path / "images").exists()


def test_colmap_export_of_no_keyframes_is_an_error(tmp_path):
    with pytest.raises(ValueError, match="empty"):
        export.export_colmap(tmp_path, [])


def test_colmap_export_rejects_repeated_steps(tmp_path, keyframes):
    keyframes[1].step = keyframes[0].step
    with pytest.raises(ValueError, match="distinct"):
        export.export_colmap(tmp_path, keyframes)
