"""Open3D point clouds of a frame and of P, down-sampled once per ICP stage.

Open3D objects stay inside this package; callers see NumPy arrays.
"""

from __future__ import annotations

import contextlib

import numpy as np

from ..cloud import CellSet
from .config import RegistrationConfig


def o3d():
    import open3d

    return open3d


def cloud(points: np.ndarray, colors: np.ndarray | None = None):
    pc = o3d().geometry.PointCloud(o3d().utility.Vector3dVector(np.ascontiguousarray(points, np.float64)))
    if colors is not None:
        pc.colors = o3d().utility.Vector3dVector(np.ascontiguousarray(colors, np.float64))
    return pc


@contextlib.contextmanager
def open3d_threads(n: int):
    """Limit Open3D's threads inside the block (a process-wide setting, restored after)."""
    u = o3d().utility
    before = u.get_max_threads()
    u.set_max_threads(n)
    try:
        yield
    finally:
        u.set_max_threads(before)


def estimate_normals(pc, voxel: float, cfg: RegistrationConfig) -> None:
    """Normals from the nearest ``normal_knn`` points (within a generous radius), not a fixed
    radius: a far object or a small image samples sparsely."""
    pc.estimate_normals(o3d().geometry.KDTreeSearchParamHybrid(radius=cfg.refine.normal_radius_gain * voxel,
                                                               max_nn=cfg.refine.normal_knn))


class Pyramid:
    """One cloud down-sampled at each ICP stage's voxel, with normals; FPFH features lazily."""

    def __init__(self, points: np.ndarray, colors: np.ndarray, cfg: RegistrationConfig, normals: bool):
        self.cfg = cfg
        self.full = cloud(points, colors)
        self.levels = []
        for voxel, _ in cfg.refine.stages:
            pc = self.full.voxel_down_sample(voxel)
            if normals:
                estimate_normals(pc, voxel, cfg)
            self.levels.append(pc)
        self._coarse = None
        self._spacing = None

    @property
    def spacing(self) -> float:
        """Median nearest-neighbour distance of the finest level, m (inf with under two points)."""
        if self._spacing is None:
            pc = self.levels[-1]
            self._spacing = (float(np.median(np.asarray(pc.compute_nearest_neighbor_distance())))
                             if len(pc.points) >= 2 else float("inf"))
        return self._spacing

    def coarse(self, voxel: float, features: bool = True):
        """(cloud at ``voxel``, its FPFH features) for the coarse stage; with ``features`` the cloud
        has normals and the features have radius fpfh_radius scaled like the voxel, without them
        (KISS-Matcher computes its own from the points) the features are None."""
        if self._coarse is None or self._coarse[0] != voxel or (features and self._coarse[2] is None):
            pc = self.full.voxel_down_sample(voxel)
            f = None
            if features:
                estimate_normals(pc, voxel, self.cfg)
                radius = self.cfg.coarse.fpfh_radius * voxel / self.cfg.coarse.voxel
                f = o3d().pipelines.registration.compute_fpfh_feature(
                    pc, o3d().geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=100))
            self._coarse = (voxel, pc, f)
        return self._coarse[1:]


def crop_near(target, points: np.ndarray, reach: float):
    """The target's points within ``reach`` of one of ``points`` [N, 3]."""
    from scipy.spatial import cKDTree

    tp = np.asarray(target.points)
    near = CellSet(points, reach).contains(tp)  # a cheap superset first: the cells around the points'
    idx = np.flatnonzero(near)
    d, _ = cKDTree(points).query(tp[idx], distance_upper_bound=reach)
    return target.select_by_index(idx[np.isfinite(d)])


class Frame:
    """A frame's object points [M, 3] (camera frame) and colours [M, 3], with what registering
    it computes once whatever the guess: its down-sampled levels and its coarse result."""

    def __init__(self, points_cam: np.ndarray, colors: np.ndarray):
        self.points_cam, self.colors = points_cam, colors
        self._pyramid: Pyramid | None = None
        self.coarse: tuple | None = None  # (the target's version, the coarse stage's (T, inliers, ok))

    def pyramid(self, cfg: RegistrationConfig) -> Pyramid:
        if self._pyramid is None or self._pyramid.cfg is not cfg:
            self._pyramid = Pyramid(self.points_cam, self.colors, cfg, normals=False)
            self.coarse = None
        return self._pyramid
