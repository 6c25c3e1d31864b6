"""RGB-D and mask rendering by ray casting (Open3D ``RaycastingScene``), no GPU needed.

Two static ray-casting scenes are built once: the room in world coordinates and the
object in its own frame O. Each frame the camera rays are cast into the room, and the
rays of the pixels inside the object's projected bounding box are moved into O and cast
against the object; per pixel the nearer hit wins and the object's hits form the mask.

Shading is Lambertian under lights fixed in the world (an ambient term plus two
directional lights, no camera headlight and no shadows), so a surface's colour changes
with its orientation in the world but not with the viewpoint. Albedo comes from the
textures at the hit's barycentric coordinates; normals are the interpolated vertex
normals. Depth is metric z-depth along the optical axis (0 where invalid).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..config import NonNegative, Share, checked
from .agent import CameraConfig
from .mesh import TexturedMesh
from .shading import Hits, Lights, TaichiComposer, compose_numpy


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class LightingConfig:
    """World-fixed lights; directions point from the surface towards the light."""

    ambient: Share = 0.40  # light every surface gets, whatever its normal
    key_dir: tuple[float, float, float] = (0.35, 0.55, 1.0)  # towards the key light, world frame (normalised)
    key: Share = 0.50  # the key light's strength
    fill_dir: tuple[float, float, float] = (-0.6, -0.3, 0.45)  # towards the fill light
    fill: Share = 0.22  # the fill light's strength


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class DepthNoiseConfig:
    """Optional axial depth noise, sigma(z) = base + quad (z - 0.4)^2 (Kinect-like); off by default."""

    enabled: bool = False  # add the noise to every depth image
    base: NonNegative = 0.0012  # metres
    quad: NonNegative = 0.0019  # metres per m^2


def _o3d():
    import open3d as o3d

    return o3d


class RaycastRenderer:
    """Renders (rgb uint8 [H,W,3], depth float32 [H,W], mask bool [H,W]) of room + object.

    ``fast`` composes the hits with the Taichi kernel; ``fast=False`` uses the NumPy
    reference (same picture, several times slower).
    """

    def __init__(self, scene_mesh: TexturedMesh, object_mesh: TexturedMesh, camera: CameraConfig,
                 lighting: LightingConfig = LightingConfig(), fast: bool = True):
        o3d = _o3d()
        self.cam = camera
        self.scene_mesh, self.object_mesh = scene_mesh, object_mesh
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(scene_mesh.vertices.astype(np.float32)),
                                  o3d.core.Tensor(scene_mesh.triangles.astype(np.uint32)))
        self._object = o3d.t.geometry.RaycastingScene()
        self._object.add_triangles(o3d.core.Tensor(object_mesh.vertices.astype(np.float32)),
                                   o3d.core.Tensor(object_mesh.triangles.astype(np.uint32)))
        K = camera.K
        u, v = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
        # camera-frame ray directions with unit z: Open3D's t_hit is then the z-depth
        self._dirs_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)],
                                  -1).reshape(-1, 3).astype(np.float32)
        lo, hi = object_mesh.bounds()
        self._obj_corners = np.array(
            [[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        )
        self._rays = np.empty((camera.width * camera.height, 6), np.float32)
        dirs = np.array([lighting.key_dir, lighting.fill_dir], np.float32)
        self.lights = Lights(
            ambient=np.float32(lighting.ambient),
            dirs=dirs / np.linalg.norm(dirs, axis=1, keepdims=True),
            gains=np.array([lighting.key, lighting.fill], np.float32),
        )
        self._composer = TaichiComposer(scene_mesh, object_mesh, self.lights, len(self._rays)) if fast else None

    def cast(self, T_world_cam: np.ndarray, T_world_obj: np.ndarray) -> Hits:
        """Cast the frame's rays into the room and, inside its projected box, the object."""
        o3d = _o3d()
        R = T_world_cam[:3, :3].astype(np.float32)
        o = T_world_cam[:3, 3].astype(np.float32)
        rays = self._rays
        if self._composer is not None:
            self._composer.make_rays(self._dirs_cam, R, o, rays)
        else:
            rays[:, :3] = o
            rays[:, 3:] = self._dirs_cam @ R.T
        hit_s = self._scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
        obj_px = self._object_pixels(T_world_cam, T_world_obj)
        R_wo = T_world_obj[:3, :3].astype(np.float32)
        if len(obj_px):
            o_obj = R_wo.T @ (o - T_world_obj[:3, 3].astype(np.float32))
            r_obj = np.empty((len(obj_px), 6), np.float32)
            r_obj[:, :3] = o_obj
            r_obj[:, 3:] = rays[obj_px, 3:] @ R_wo  # R_wo^T d, row-wise
            hit_o = self._object.cast_rays(o3d.core.Tensor.from_numpy(r_obj))
            t_o, prim_o, uv_o = (hit_o[k].numpy() for k in ("t_hit", "primitive_ids", "primitive_uvs"))
        else:
            t_o, prim_o, uv_o = np.zeros(0, np.float32), np.zeros(0, np.uint32), np.zeros((0, 2), np.float32)
        return Hits(
            rays=rays,
            t_s=hit_s["t_hit"].numpy(),
            prim_s=hit_s["primitive_ids"].numpy(),
            uv_s=hit_s["primitive_uvs"].numpy(),
            obj_px=obj_px,
            t_o=t_o,
            prim_o=prim_o,
            uv_o=uv_o,
            R_world_obj=R_wo,
        )

    def render(self, T_world_cam: np.ndarray, T_world_obj: np.ndarray):
        h = self.cast(T_world_cam, T_world_obj)
        if self._composer is not None:
            rgb, depth, mask = self._composer.compose(h, self.cam.near, self.cam.far)
        else:
            rgb, depth, mask = compose_numpy(h, self.scene_mesh, self.object_mesh, self.lights, self.cam.near,
                                             self.cam.far)
        H, W = self.cam.height, self.cam.width
        return rgb.reshape(H, W, 3), depth.reshape(H, W), mask.reshape(H, W)

    def scene_hit(self, origins: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """Ray parameter [N] of the first room hit along origins + t dirs (inf if none)."""
        return self.cast_room(np.hstack([origins, dirs]).astype(np.float32))

    def cast_room(self, rays: np.ndarray) -> np.ndarray:
        """Ray parameter [N] of the first room hit for rays [N, 6] float32 (origin, direction)."""
        o3d = _o3d()
        return self._scene.cast_rays(o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays, np.float32)))[
            "t_hit"
        ].numpy()

    def _object_pixels(self, T_world_cam: np.ndarray, T_world_obj: np.ndarray) -> np.ndarray:
        """Flat indices of pixels inside the projection of the object's bounding box.

        The box is clipped against the near plane first, so an object beside or around
        the camera costs only the pixels it can cover.
        """
        cam = self.cam
        T_cam_obj = np.linalg.inv(T_world_cam) @ T_world_obj
        p = self._obj_corners @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]  # [8, 3] in C
        front = p[:, 2] >= cam.near
        if not front.any():
            return np.zeros(0, np.int64)
        pts = [p[front]]
        if not front.all():  # add where the box's edges cross the near plane
            a, b = p[_BOX_EDGES[:, 0]], p[_BOX_EDGES[:, 1]]
            cross = (a[:, 2] >= cam.near) != (b[:, 2] >= cam.near)
            a, b = a[cross], b[cross]
            t = (cam.near - a[:, 2]) / (b[:, 2] - a[:, 2])
            pts.append(a + t[:, None] * (b - a))
        p = np.vstack(pts)
        K = cam.K
        u = K[0, 0] * p[:, 0] / p[:, 2] + K[0, 2]
        v = K[1, 1] * p[:, 1] / p[:, 2] + K[1, 2]
        u0, u1 = max(int(np.floor(u.min())), 0), min(int(np.ceil(u.max())), cam.width - 1)
        v0, v1 = max(int(np.floor(v.min())), 0), min(int(np.ceil(v.max())), cam.height - 1)
        if u0 > u1 or v0 > v1:
            return np.zeros(0, np.int64)
        cols = np.arange(u0, u1 + 1)
        rows = np.arange(v0, v1 + 1)
        return (rows[:, None] * cam.width + cols[None, :]).ravel()


# corner index = 4 * ix + 2 * iy + iz (see _obj_corners); edges differ in one bit
_BOX_EDGES = np.array([(i, i ^ bit) for i in range(8) for bit in (1, 2, 4) if i < i ^ bit])


def add_depth_noise(depth: np.ndarray, cfg: DepthNoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """Axial Gaussian noise on valid depths (0 stays 0)."""
    if not cfg.enabled:
        return depth
    sigma = cfg.base + cfg.quad * (depth - 0.4) ** 2
    noisy = depth + (rng.standard_normal(depth.shape) * sigma).astype(np.float32)
    return np.where(depth > 0, np.maximum(noisy, 0.0), 0.0).astype(np.float32)
