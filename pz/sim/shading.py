"""Turning ray hits into RGB-D + mask: a Taichi kernel and its plain NumPy twin.

Both compose the same picture from the room's hits (all pixels) and the object's hits
(the pixels inside its projected bounding box): the nearer hit wins, the object's hits
form the mask, albedo is the nearest texel at the interpolated texture coordinate, the
normal is the interpolated vertex normal turned towards the camera, and the shade is
ambient plus two world-fixed directional lights. ``compose_numpy`` is the reference the
tests hold ``compose_taichi`` to.
"""

# No `from __future__ import annotations` here: Taichi reads the kernels' annotations.
import dataclasses
import functools

import numpy as np

from .mesh import TexturedMesh


@dataclasses.dataclass(kw_only=True)
class Hits:
    """Ray-cast results of one frame.

    rays:    [N, 6] float32 world rays (origin, direction with unit camera z)
    t_s:     [N] float32 room hit parameter = z-depth (inf: no hit)
    prim_s:  [N] uint32 room triangle ids; uv_s [N, 2] float32 barycentrics
    obj_px:  [M] int64 pixels whose rays were cast against the object
    t_o, prim_o, uv_o: the object's results for those M rays
    R_world_obj: [3, 3] float32
    """

    rays: np.ndarray
    t_s: np.ndarray
    prim_s: np.ndarray
    uv_s: np.ndarray
    obj_px: np.ndarray
    t_o: np.ndarray
    prim_o: np.ndarray
    uv_o: np.ndarray
    R_world_obj: np.ndarray


@dataclasses.dataclass(frozen=True, kw_only=True)
class Lights:
    ambient: float
    dirs: np.ndarray  # [2, 3] unit vectors towards the lights
    gains: np.ndarray  # [2]


def _shade_numpy(mesh: TexturedMesh, prim, uv, dirs, R, lights: Lights):
    albedo = mesh.albedo(prim, uv[:, 0], uv[:, 1])
    n = mesh.smooth_normal(prim, uv[:, 0], uv[:, 1])
    if R is not None:
        n = n @ R.T
    flip = np.einsum("ij,ij->i", n, dirs) > 0
    n[flip] *= -1.0
    shade = np.full(len(n), lights.ambient, np.float32)
    for d, k in zip(lights.dirs, lights.gains):
        shade += np.float32(k) * np.maximum(n @ d, 0.0)
    return albedo * shade[:, None]


def compose_numpy(h: Hits, scene: TexturedMesh, obj: TexturedMesh, lights: Lights, near: float, far: float):
    """Reference composition: (rgb uint8 [N, 3], depth float32 [N], mask bool [N])."""
    n = len(h.t_s)
    depth = h.t_s.copy()
    mask = np.zeros(n, bool)
    nearer = h.t_o < h.t_s[h.obj_px]
    obj_sel = h.obj_px[nearer]
    depth[obj_sel] = h.t_o[nearer]
    mask[obj_sel] = True
    rgb = np.zeros((n, 3), np.float32)
    dirs = h.rays[:, 3:]
    scene_sel = np.flatnonzero(np.isfinite(h.t_s) & ~mask)
    if len(scene_sel):
        rgb[scene_sel] = _shade_numpy(scene, h.prim_s[scene_sel], h.uv_s[scene_sel], dirs[scene_sel], None, lights)
    if len(obj_sel):
        rgb[obj_sel] = _shade_numpy(obj, h.prim_o[nearer], h.uv_o[nearer], dirs[obj_sel], h.R_world_obj, lights)
    valid = np.isfinite(depth) & (depth >= near) & (depth <= far)
    depth = np.where(valid, depth, 0.0).astype(np.float32)
    return np.clip(rgb * 255.0 + 0.5, 0, 255).astype(np.uint8), depth, mask


# ----------------------------------------------------------------------------- Taichi


@functools.cache
def _kernels():
    """Define the Taichi kernels (once; after ``render.backend.ensure_init``)."""
    import taichi as ti

    from render.backend import ensure_init

    ensure_init()

    @ti.func
    def shade_hit(prim, bu, bv, dx, dy, dz, packed: ti.template(), tex: ti.template(), R: ti.template(),
                  rotate: ti.template(), light: ti.template()):
        # packed[prim]: corner normals n0 n1 n2 (0..8), corner uvs (9..14), material (15)
        w0 = 1.0 - bu - bv
        nx = w0 * packed[prim, 0] + bu * packed[prim, 3] + bv * packed[prim, 6]
        ny = w0 * packed[prim, 1] + bu * packed[prim, 4] + bv * packed[prim, 7]
        nz = w0 * packed[prim, 2] + bu * packed[prim, 5] + bv * packed[prim, 8]
        inv = 1.0 / ti.max(ti.sqrt(nx * nx + ny * ny + nz * nz), 1e-12)
        nx, ny, nz = nx * inv, ny * inv, nz * inv
        if ti.static(rotate):
            rx = R[0, 0] * nx + R[0, 1] * ny + R[0, 2] * nz
            ry = R[1, 0] * nx + R[1, 1] * ny + R[1, 2] * nz
            rz = R[2, 0] * nx + R[2, 1] * ny + R[2, 2] * nz
            nx, ny, nz = rx, ry, rz
        if nx * dx + ny * dy + nz * dz > 0.0:
            nx, ny, nz = -nx, -ny, -nz
        shade = light[0]
        for k in ti.static(range(2)):
            base = 1 + 4 * k
            shade += light[base + 3] * ti.max(
                nx * light[base] + ny * light[base + 1] + nz * light[base + 2], 0.0)
        tu = w0 * packed[prim, 9] + bu * packed[prim, 11] + bv * packed[prim, 13]
        tv = w0 * packed[prim, 10] + bu * packed[prim, 12] + bv * packed[prim, 14]
        s = tex.shape[1]  # a power of two: wrap with a bit mask, as Python's % would
        ix = ti.cast(ti.floor(tu * s), ti.i32) & (s - 1)
        iy = ti.cast(ti.floor((1.0 - tv) * s), ti.i32) & (s - 1)
        texel = tex[ti.cast(packed[prim, 15], ti.i32), iy, ix]  # 0x00BBGGRR
        r = ti.cast(texel & 0xFF, ti.f32)
        g = ti.cast((texel >> 8) & 0xFF, ti.f32)
        b = ti.cast((texel >> 16) & 0xFF, ti.f32)
        return ti.Vector([r, g, b]) * (shade / 255.0)

    @ti.func
    def store(rgb: ti.template(), i, c):
        for ch in ti.static(range(3)):
            rgb[i, ch] = ti.cast(ti.min(ti.max(c[ch] * 255.0 + 0.5, 0.0), 255.0), ti.u8)

    @ti.kernel
    def make_rays(dirs_cam: ti.types.ndarray(), R: ti.types.ndarray(), o: ti.types.ndarray(),
                  rays: ti.types.ndarray()):
        for i in range(dirs_cam.shape[0]):
            for r in ti.static(range(3)):
                rays[i, r] = o[r]
                rays[i, 3 + r] = R[r, 0] * dirs_cam[i, 0] + R[r, 1] * dirs_cam[i, 1] + R[r, 2] * dirs_cam[i, 2]

    @ti.kernel
    def object_pass(rays: ti.types.ndarray(), t_s: ti.types.ndarray(), obj_px: ti.types.ndarray(),
                    t_o: ti.types.ndarray(), prim_o: ti.types.ndarray(), uv_o: ti.types.ndarray(),
                    packed: ti.types.ndarray(), tex: ti.types.ndarray(), R: ti.types.ndarray(),
                    light: ti.types.ndarray(), near: ti.f32, far: ti.f32,
                    rgb: ti.types.ndarray(), depth: ti.types.ndarray(), mask: ti.types.ndarray()):
        for j in range(obj_px.shape[0]):
            i = obj_px[j]
            if t_o[j] < t_s[i]:
                t = t_o[j]
                mask[i] = ti.u8(1)
                depth[i] = t if (t >= near and t <= far) else 0.0
                c = shade_hit(ti.cast(prim_o[j], ti.i32), uv_o[j, 0], uv_o[j, 1], rays[i, 3], rays[i, 4],
                              rays[i, 5], packed, tex, R, True, light)
                store(rgb, i, c)

    @ti.kernel
    def scene_pass(
        rays: ti.types.ndarray(),
        t_s: ti.types.ndarray(),
        prim_s: ti.types.ndarray(),
        uv_s: ti.types.ndarray(),
        packed: ti.types.ndarray(),
        tex: ti.types.ndarray(),
        R: ti.types.ndarray(),
        light: ti.types.ndarray(),
        near: ti.f32,
        far: ti.f32,
        rgb: ti.types.ndarray(),
        depth: ti.types.ndarray(),
        mask: ti.types.ndarray(),
    ):
        for i in range(t_s.shape[0]):
            if mask[i] == 0:
                t = t_s[i]
                if prim_s[i] == ti.u32(0xFFFFFFFF):
                    depth[i] = 0.0
                    for ch in ti.static(range(3)):
                        rgb[i, ch] = ti.u8(0)
                else:
                    depth[i] = t if (t >= near and t <= far) else 0.0
                    c = shade_hit(ti.cast(prim_s[i], ti.i32), uv_s[i, 0], uv_s[i, 1], rays[i, 3], rays[i, 4],
                                  rays[i, 5], packed, tex, R, False, light)
                    store(rgb, i, c)

    return make_rays, object_pass, scene_pass


class TaichiComposer:
    """Holds the meshes' arrays in the kernels' layout and output buffers for one image size."""

    def __init__(self, scene: TexturedMesh, obj: TexturedMesh, lights: Lights, n_pixels: int):
        self.kernels = _kernels()
        self.scene = self._mesh_arrays(scene)
        self.obj = self._mesh_arrays(obj)
        light = [lights.ambient]
        for d, k in zip(lights.dirs, lights.gains):
            light += [float(d[0]), float(d[1]), float(d[2]), float(k)]
        self.light = np.array(light, np.float32)
        self.rgb = np.zeros((n_pixels, 3), np.uint8)
        self.depth = np.zeros(n_pixels, np.float32)
        self.mask = np.zeros(n_pixels, np.uint8)
        self._eye = np.eye(3, dtype=np.float32)

    @staticmethod
    def _mesh_arrays(m: TexturedMesh):
        """(packed [T, 16] float32, textures [M, S, S] uint32 RGB) for cache-friendly lookups."""
        packed = np.concatenate([m.normals[m.triangles].reshape(-1, 9), m.uvs.reshape(-1, 6),
                                 m.material[:, None].astype(np.float32)], axis=1)
        t = m.textures.astype(np.uint32)
        tex = t[..., 0] | (t[..., 1] << 8) | (t[..., 2] << 16)
        return np.ascontiguousarray(packed, np.float32), np.ascontiguousarray(tex)

    def make_rays(self, dirs_cam: np.ndarray, R: np.ndarray, o: np.ndarray, rays: np.ndarray):
        self.kernels[0](dirs_cam, np.ascontiguousarray(R, np.float32), np.ascontiguousarray(o, np.float32), rays)

    def compose(self, h: Hits, near: float, far: float):
        _, object_pass, scene_pass = self.kernels
        self.mask.fill(0)
        if len(h.obj_px):
            object_pass(h.rays, h.t_s, h.obj_px, h.t_o, h.prim_o, h.uv_o, *self.obj,
                        np.ascontiguousarray(h.R_world_obj, np.float32), self.light, near, far,
                        self.rgb, self.depth, self.mask)
        scene_pass(h.rays, h.t_s, h.prim_s, h.uv_s, *self.scene, self._eye, self.light, near, far,
                   self.rgb, self.depth, self.mask)
        return self.rgb.copy(), self.depth.copy(), self.mask.astype(bool)
