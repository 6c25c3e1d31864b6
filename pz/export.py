"""Exports of what the system mapped: point clouds and Gaussian sets as PLY, keyframes as a
COLMAP sparse model.

These are the files other tools read (Open3D and MeshLab for clouds, splat viewers for
Gaussians, COLMAP-based pipelines such as 3DGS or nerfstudio for posed images), so the
exported object can be inspected or re-optimised elsewhere. Open3D and pycolmap objects stay
inside this module; callers pass NumPy arrays and our own types.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

import render

from .keyframes import Keyframe

# Per image, at most this many pixels become 2D points of the COLMAP model: a keyframe with
# more valid pixels keeps every k-th of them (k = ceil(M / cap), in the order of ``uv``), so
# that a large capture stays a model of a few hundred MB at most.
MAX_OBSERVATIONS_PER_IMAGE = 20000


def save_point_cloud_ply(path: str | Path, points: np.ndarray, colors: np.ndarray | None = None) -> Path:
    """Write a point cloud as a binary little-endian PLY (double x y z, uchar red green blue).

    points: [N, 3] float, metres, N >= 1 (a PLY of no points is refused by Open3D).
    colors: [N, 3] float in [0, 1], or None for an uncoloured cloud.
    Parent directories are created. Returns the path written.
    """
    import open3d as o3d  # local: importing this module should not load Open3D

    path = Path(path)
    if path.suffix.lower() != ".ply":
        raise ValueError(f"point cloud path must end in .ply (Open3D picks the format by suffix), got {path}")
    points = _finite_array("points", points, (None, 3))
    if len(points) == 0:
        raise ValueError("cannot write a point cloud of no points")
    cloud = o3d.geometry.PointCloud()
    cloud.points = o3d.utility.Vector3dVector(points)
    if colors is not None:
        colors = _finite_array("colors", colors, (len(points), 3))
        if colors.min() < 0.0 or colors.max() > 1.0:
            raise ValueError(f"colors must lie in [0, 1], got range [{colors.min()}, {colors.max()}]")
        cloud.colors = o3d.utility.Vector3dVector(colors)
    path.parent.mkdir(parents=True, exist_ok=True)
    if not o3d.io.write_point_cloud(str(path), cloud, write_ascii=False):
        raise OSError(f"Open3D could not write the point cloud to {path}")
    return path


def save_gaussians_ply(path: str | Path, gaussians: render.Gaussians) -> Path:
    """Write a Gaussian set as a 3DGS-layout PLY (see ``render.ply``); parent directories are
    created. Returns the path written."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    render.save_ply(path, gaussians)
    return path


def export_capture(out_dir: str | Path, mapper) -> dict[str, Path]:
    """Everything an ``ObjectMapper`` built, in the object frame O: ``cloud.ply`` (the point cloud
    P), ``gaussians.ply`` (G_O, 3DGS layout; when the mapper keeps one) and ``colmap/`` (its
    keyframes, images and points). Returns the paths by name."""
    out = Path(out_dir)
    paths: dict[str, Path] = {}
    if not mapper.initialised:
        raise ValueError("the mapper has not seen the object yet: nothing to export")
    paths["cloud"] = save_point_cloud_ply(out / "cloud.ply", mapper.cloud.points, mapper.cloud.colors)
    if mapper.model is not None and len(mapper.model):
        paths["gaussians"] = save_gaussians_ply(out / "gaussians.ply", mapper.model.gaussians())
    if len(mapper.keyframes):
        paths["colmap"] = export_colmap(out / "colmap", list(mapper.keyframes), voxel=mapper.cloud.voxel)
    return paths


def export_colmap(out_dir: str | Path, keyframes: Sequence[Keyframe], voxel: float = 0.005,
                  write_images: bool = True) -> Path:
    """Write keyframes as a COLMAP sparse model (binary) in ``out_dir/sparse/0``; return that path.

    The object frame O is COLMAP's world: image i's cam_from_world is inverse(T_obj_cam) and
    its name is ``kf_{step:05d}.png`` (written to ``out_dir/images`` when ``write_images``).
    There is one PINHOLE camera per distinct (K, width, height). The keyframes' object points
    are merged on a grid of ``voxel`` metres: the points of one voxel become one 3D point at
    their mean position with their mean colour, observed once by each image that has pixels
    there (by its pixel nearest the mean). At most ``MAX_OBSERVATIONS_PER_IMAGE`` pixels per
    image are used (an evenly strided subset). COLMAP puts the first pixel's centre at
    (0.5, 0.5) while ours is at (0, 0), so the principal point and every 2D point are shifted
    by half a pixel. A voxel seen by only one image gives a 3D point with a track of length 1.
    """
    import cv2
    import pycolmap  # local: importing this module should not load COLMAP

    keyframes = list(keyframes)
    if not keyframes:
        raise ValueError("cannot export an empty list of keyframes to COLMAP")
    if not (np.isfinite(voxel) and voxel > 0):
        raise ValueError(f"voxel must be a positive size in metres, got {voxel}")
    names = [f"kf_{kf.step:05d}.png" for kf in keyframes]
    if len(set(names)) != len(names):
        raise ValueError(f"keyframe steps must be distinct (they name the images), got {[kf.step for kf in keyframes]}")
    for kf in keyframes:
        _check_keyframe(kf)
    merged = _merge_on_voxels(keyframes, voxel, MAX_OBSERVATIONS_PER_IMAGE)

    out_dir = Path(out_dir)
    sparse_dir = out_dir / "sparse" / "0"
    sparse_dir.mkdir(parents=True, exist_ok=True)
    if write_images:
        (out_dir / "images").mkdir(parents=True, exist_ok=True)
        for kf, name in zip(keyframes, names):
            if not cv2.imwrite(str(out_dir / "images" / name), cv2.cvtColor(kf.rgb, cv2.COLOR_RGB2BGR)):
                raise OSError(f"could not write {out_dir / 'images' / name}")

    rec = pycolmap.Reconstruction()
    camera_ids: dict[tuple[bytes, int, int], int] = {}
    camera_of: list[int] = []  # camera id of each keyframe
    for kf in keyframes:
        key = (np.asarray(kf.K, np.float64).tobytes(), kf.width, kf.height)
        if key not in camera_ids:
            camera_ids[key] = len(camera_ids) + 1
            fx, fy, cx, cy = kf.K[0, 0], kf.K[1, 1], kf.K[0, 2], kf.K[1, 2]
            rec.add_camera_with_trivial_rig(pycolmap.Camera(
                camera_id=camera_ids[key], model=pycolmap.CameraModelId.PINHOLE, width=kf.width, height=kf.height,
                params=[fx, fy, cx + 0.5, cy + 0.5]))
        camera_of.append(camera_ids[key])

    # observations grouped by image, in pixel order; point2D_idx is the position in that group
    by_image = np.lexsort((merged.obs_pixel, merged.obs_image))
    point2D_idx = np.empty(len(by_image), np.int64)
    for i, kf in enumerate(keyframes):
        rows = by_image[merged.obs_image[by_image] == i]
        point2D_idx[rows] = np.arange(len(rows))
        xy = kf.uv[merged.obs_pixel[rows]].astype(np.float64) + 0.5  # COLMAP's pixel centres
        image = pycolmap.Image(name=names[i], keypoints=xy, camera_id=camera_of[i], image_id=i + 1)
        T_cam_obj = _rigid_inverse(kf.T_obj_cam)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(T_cam_obj[:3]))

    by_point = np.argsort(merged.obs_point, kind="stable")
    starts = np.searchsorted(merged.obs_point[by_point], np.arange(len(merged.xyz) + 1))
    for p in range(len(merged.xyz)):
        rows = by_point[starts[p]:starts[p + 1]]
        track = pycolmap.Track([pycolmap.TrackElement(int(merged.obs_image[r]) + 1, int(point2D_idx[r])) for r in rows])
        rec.add_point3D(merged.xyz[p], track, merged.rgb[p])
    rec.update_point_3d_errors()  # so the model carries each point's reprojection error
    rec.write(sparse_dir)
    return sparse_dir


@dataclasses.dataclass(kw_only=True)
class _VoxelPoints:
    """Keyframe pixels merged on a voxel grid: P points and their O observations."""

    xyz: np.ndarray  # [P, 3] float64 mean position of each voxel's pixels, object frame, metres
    rgb: np.ndarray  # [P, 3] uint8 their mean colour
    obs_image: np.ndarray  # [O] int64 keyframe index of each observation
    obs_pixel: np.ndarray  # [O] int64 its row in that keyframe's uv / points_obj
    obs_point: np.ndarray  # [O] int64 the point it observes


def _merge_on_voxels(keyframes: list[Keyframe], voxel: float, cap: int) -> _VoxelPoints:
    """Merge the keyframes' object points on a grid of ``voxel`` metres, keeping one observation
    per (image, voxel): the pixel whose point is nearest the voxel's mean."""
    picks = [np.arange(0, len(kf.uv), max(1, -(-len(kf.uv) // cap))) for kf in keyframes]
    pts = np.concatenate([np.asarray(kf.points_obj, np.float64)[s] for kf, s in zip(keyframes, picks)])
    cols = np.concatenate([np.asarray(kf.colors, np.float64)[s] for kf, s in zip(keyframes, picks)])
    image = np.concatenate([np.full(len(s), i, np.int64) for i, s in enumerate(picks)])
    pixel = np.concatenate(picks).astype(np.int64)
    if len(pts) == 0:
        empty = np.zeros(0, np.int64)
        return _VoxelPoints(
            xyz=np.zeros((0, 3)), rgb=np.zeros((0, 3), np.uint8), obs_image=empty, obs_pixel=empty, obs_point=empty
        )

    _, point = np.unique(np.floor(pts / voxel).astype(np.int64), axis=0, return_inverse=True)
    point = point.reshape(-1)
    n = int(point.max()) + 1
    count = np.bincount(point, minlength=n)[:, None]
    xyz = np.stack([np.bincount(point, pts[:, d], n) for d in range(3)], 1) / count
    mean_rgb = np.stack([np.bincount(point, cols[:, d], n) for d in range(3)], 1) / count
    rgb = np.clip(np.rint(mean_rgb * 255.0), 0, 255).astype(np.uint8)

    dist = np.linalg.norm(pts - xyz[point], axis=1)
    order = np.lexsort((dist, image, point))  # by point, then image, nearest first
    first = np.ones(len(order), bool)
    first[1:] = (point[order][1:] != point[order][:-1]) | (image[order][1:] != image[order][:-1])
    keep = order[first]
    return _VoxelPoints(xyz=xyz, rgb=rgb, obs_image=image[keep], obs_pixel=pixel[keep], obs_point=point[keep])


def _check_keyframe(kf: Keyframe) -> None:
    """ValueError naming the keyframe if its arrays disagree or cannot be written to COLMAP."""
    where = f"keyframe at step {kf.step}"
    T = np.asarray(kf.T_obj_cam, np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"{where}: T_obj_cam must be a finite [4, 4] matrix, got shape {T.shape}")
    K = np.asarray(kf.K, np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 1] != 0.0 or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"{where}: K must be a finite [3, 3] pinhole matrix without skew, got {K.tolist()}")
    if kf.rgb.ndim != 3 or kf.rgb.shape[2] != 3 or kf.rgb.dtype != np.uint8:
        raise ValueError(f"{where}: rgb must be [H, W, 3] uint8, got {kf.rgb.shape} {kf.rgb.dtype}")
    m = len(kf.uv)
    uv = np.asarray(kf.uv)
    if uv.shape != (m, 2) or (m and (uv.min(0) < 0).any()) or (m and (uv.max(0) >= (kf.width, kf.height)).any()):
        raise ValueError(f"{where}: uv must be [M, 2] (column, row) inside the {kf.width}x{kf.height} image")
    _finite_array(f"{where}: points_obj", kf.points_obj, (m, 3))
    _finite_array(f"{where}: colors", kf.colors, (m, 3))


def _finite_array(name: str, a: np.ndarray, shape: tuple[int | None, int]) -> np.ndarray:
    """``a`` as float64, with a ValueError unless it has ``shape`` (None = any length) and is finite."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != shape[1] or (shape[0] is not None and a.shape[0] != shape[0]):
        want = f"[{'N' if shape[0] is None else shape[0]}, {shape[1]}]"
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} holds {int(np.sum(~np.isfinite(a)))} NaN or infinite values")
    return a


def _rigid_inverse(T_a_b: np.ndarray) -> np.ndarray:
    """T_b_a [4, 4] of a rigid T_a_b [4, 4]."""
    R, t = T_a_b[:3, :3], T_a_b[:3, 3]
    T_b_a = np.eye(4)
    T_b_a[:3, :3] = R.T
    T_b_a[:3, 3] = -R.T @ t
    return T_b_a
