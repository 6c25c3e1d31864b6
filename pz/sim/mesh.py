"""Textured triangle meshes: our own small type, primitive builders and user-file loading.

A ``TexturedMesh`` keeps what the ray-cast sensor needs per hit: smooth vertex normals
(interpolated with the hit's barycentric coordinates), per-corner texture coordinates and a
material index into a stack of equally sized RGB textures. Open3D objects stay inside
``load_mesh``; everything else sees NumPy arrays.
"""

from __future__ import annotations

import dataclasses
import logging
from pathlib import Path

import cv2
import numpy as np

from ..config import ConfigError, Positive, checked

log = logging.getLogger(__name__)

SUPPORTED_SUFFIXES = (".obj", ".ply", ".glb", ".gltf")


class MeshLoadError(ValueError):
    """A mesh file that is missing, unreadable or empty; the message names the file."""


@dataclasses.dataclass(kw_only=True)
class TexturedMesh:
    """A triangle mesh with smooth normals and textures.

    vertices:  [V, 3] float64, metres
    triangles: [T, 3] int32, counter-clockwise seen from outside (outward face normals)
    normals:   [V, 3] float32, unit vertex normals (shared vertices give smooth shading)
    uvs:       [T, 3, 2] float32, texture coordinates of each triangle corner (wrapped)
    material:  [T] int32, index into ``textures``
    textures:  [M, S, S, 3] uint8, one square RGB texture per material, S a power of two
    """

    vertices: np.ndarray
    triangles: np.ndarray
    normals: np.ndarray
    uvs: np.ndarray
    material: np.ndarray
    textures: np.ndarray

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(self.vertices, np.float64)
        self.triangles = np.ascontiguousarray(self.triangles, np.int32)
        self.normals = np.ascontiguousarray(self.normals, np.float32)
        self.uvs = np.ascontiguousarray(self.uvs, np.float32)
        self.material = np.ascontiguousarray(self.material, np.int32)
        self.textures = np.ascontiguousarray(self.textures, np.uint8)
        n_t = len(self.triangles)
        if self.uvs.shape != (n_t, 3, 2) or self.material.shape != (n_t,):
            raise ValueError("uvs must be [T, 3, 2] and material [T]")
        if self.normals.shape != self.vertices.shape:
            raise ValueError("normals must be [V, 3] like vertices")
        if self.textures.ndim != 4 or self.textures.shape[1] != self.textures.shape[2]:
            raise ValueError("textures must be [M, S, S, 3]")
        s = self.textures.shape[1]
        if s & (s - 1):
            raise ValueError(f"texture size must be a power of two, got {s}")
        if n_t and (self.material.max() >= len(self.textures) or self.material.min() < 0):
            raise ValueError("material index out of range of textures")

    @property
    def face_normals(self) -> np.ndarray:
        """[T, 3] unit normals from the winding."""
        v = self.vertices[self.triangles]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

    @property
    def triangle_areas(self) -> np.ndarray:
        """[T] areas in m^2."""
        v = self.vertices[self.triangles]
        return 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Axis-aligned (min, max) corners."""
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    def albedo(self, prim: np.ndarray, bary_u: np.ndarray, bary_v: np.ndarray) -> np.ndarray:
        """Texture colour [N, 3] float32 in [0, 1] at hits (primitive id, barycentric u, v).

        Barycentrics follow Open3D: P = (1 - u - v) V0 + u V1 + v V2. Nearest-texel lookup
        with wrap-around.
        """
        uv = self.uvs[prim]  # [N, 3, 2]
        w0 = 1.0 - bary_u - bary_v
        tu = w0 * uv[:, 0, 0] + bary_u * uv[:, 1, 0] + bary_v * uv[:, 2, 0]
        tv = w0 * uv[:, 0, 1] + bary_u * uv[:, 1, 1] + bary_v * uv[:, 2, 1]
        s = self.textures.shape[1]
        ix = (np.floor(tu * s).astype(np.int64)) % s
        iy = (np.floor((1.0 - tv) * s).astype(np.int64)) % s
        return self.textures[self.material[prim], iy, ix].astype(np.float32) * (1.0 / 255.0)

    def smooth_normal(self, prim: np.ndarray, bary_u: np.ndarray, bary_v: np.ndarray) -> np.ndarray:
        """Interpolated unit vertex normals [N, 3] float32 at hits."""
        tri = self.triangles[prim]
        w0 = (1.0 - bary_u - bary_v)[:, None]
        n = (
            w0 * self.normals[tri[:, 0]]
            + bary_u[:, None] * self.normals[tri[:, 1]]
            + bary_v[:, None] * self.normals[tri[:, 2]]
        )
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

    def transformed(self, T_a_b: np.ndarray) -> TexturedMesh:
        """The same mesh with vertices and normals moved by a rigid transform."""
        R, t = T_a_b[:3, :3], T_a_b[:3, 3]
        return dataclasses.replace(
            self, vertices=self.vertices @ R.T + t, normals=(self.normals @ R.T.astype(np.float32))
        )

    def sample_surface(self, n: int, rng: np.random.Generator, keep_face=None):
        """Points uniform by area: (points [n,3], colours [n,3] float32, normals [n,3], prim [n]).

        ``keep_face``: optional [T] bool restricting the faces sampled.
        """
        area = self.triangle_areas.copy()
        if keep_face is not None:
            area[~keep_face] = 0.0
        prim = rng.choice(len(area), size=n, p=area / area.sum())
        r1, r2 = rng.random(n), rng.random(n)
        flip = r1 + r2 > 1.0
        r1[flip], r2[flip] = 1.0 - r1[flip], 1.0 - r2[flip]
        v = self.vertices[self.triangles[prim]]
        pts = (1.0 - r1 - r2)[:, None] * v[:, 0] + r1[:, None] * v[:, 1] + r2[:, None] * v[:, 2]
        cols = self.albedo(prim, r1.astype(np.float32), r2.astype(np.float32))
        return pts, cols, self.face_normals[prim], prim


# ----------------------------------------------------------------------------- building


class MeshBuilder:
    """Accumulates primitives with materials into one TexturedMesh."""

    def __init__(self, texture_size: int = 256):
        self.size = texture_size
        self._textures: list[np.ndarray] = []
        self._names: dict[str, int] = {}
        self._parts: list[tuple] = []

    def material(self, name: str, texture: np.ndarray) -> int:
        """Register (once) a texture under ``name`` and return its material index."""
        if name not in self._names:
            if texture.shape[:2] != (self.size, self.size):
                texture = cv2.resize(texture, (self.size, self.size), interpolation=cv2.INTER_AREA)
            self._names[name] = len(self._textures)
            self._textures.append(texture.astype(np.uint8))
        return self._names[name]

    def add(self, vertices, triangles, normals, uvs, mat: int):
        self._parts.append((np.asarray(vertices, float), np.asarray(triangles), normals, uvs, mat))

    def box(self, lo, hi, mat: int, uv_scale: float = 1.0, skip=()):
        """Axis-aligned box from corner ``lo`` to ``hi``; 4 vertices per face (flat normals).

        ``uv_scale``: metres per texture repeat. ``skip``: faces to leave out, of
        '-x', '+x', '-y', '+y', '-z', '+z' (e.g. the bottom of a box standing on the floor).
        """
        lo, hi = np.asarray(lo, float), np.asarray(hi, float)
        for axis in range(3):
            for sign in (-1, 1):
                name = ("-" if sign < 0 else "+") + "xyz"[axis]
                if name in skip:
                    continue
                a, b = (axis + 1) % 3, (axis + 2) % 3  # cyclic: e_a x e_b = e_axis
                if sign < 0:  # keep the winding counter-clockwise seen from outside
                    a, b = b, a
                c = hi[axis] if sign > 0 else lo[axis]
                quad = []
                for ua, ub in ((0, 0), (1, 0), (1, 1), (0, 1)):
                    p = np.empty(3)
                    p[axis] = c
                    p[a] = lo[a] if ua == 0 else hi[a]
                    p[b] = lo[b] if ub == 0 else hi[b]
                    quad.append(p)
                quad = np.array(quad)
                n = np.zeros(3)
                n[axis] = sign
                # horizontal faces: (x, y); vertical faces: u along the face, v up
                uv = quad[:, [0, 1] if axis == 2 else [1 - axis, 2]] / uv_scale
                tris = np.array([[0, 1, 2], [0, 2, 3]])
                self.add(quad, tris, np.tile(n, (4, 1)), uv[tris], mat)

    def revolve(self, profile, mat: int, segments: int = 48, center=(0.0, 0.0), top_cap=True,
                uv_scale: float = 1.0, phase: float = 0.0, bottom_cap=False):
        """Surface of revolution about the vertical axis through ``center``.

        profile: [(radius, z), ...] from bottom to top; smooth normals from the profile.
        ``bottom_cap`` closes the bottom with a downward-facing disc (a closed model's underside).
        """
        prof = np.asarray(profile, float)
        r, z = prof[:, 0], prof[:, 1]
        dr, dz = np.gradient(r), np.gradient(z)
        th = phase + np.linspace(0.0, 2.0 * np.pi, segments + 1)
        c, s = np.cos(th), np.sin(th)
        verts = np.stack(
            [center[0] + r[:, None] * c, center[1] + r[:, None] * s, np.repeat(z[:, None], len(th), 1)], -1
        ).reshape(-1, 3)
        # outward normal of the profile curve (dz, -dr) in (radial, z)
        nl = np.stack([dz, -dr], 1)
        nl /= np.linalg.norm(nl, axis=1, keepdims=True)
        norms = np.stack(
            [nl[:, 0:1] * c, nl[:, 0:1] * s, np.repeat(nl[:, 1:2], len(th), 1)], -1
        ).reshape(-1, 3)
        # texture: u around (arc length at the mean radius), v along the height
        u = (th - phase) * r.mean() / uv_scale
        vv = z / uv_scale
        uvv = np.stack(np.meshgrid(u, vv), -1).reshape(-1, 2)
        m = len(th)
        tris = []
        for i in range(len(r) - 1):
            for j in range(segments):
                a, b = i * m + j, i * m + j + 1
                cc, d = a + m, b + m
                tris += [[a, b, d], [a, d, cc]]
        tris = np.array(tris)
        self.add(verts, tris, norms, uvv[tris], mat)
        if top_cap:
            self.disc(center, r[-1], z[-1], mat, segments, phase, uv_scale)
        if bottom_cap:
            self.disc(center, r[0], z[0], mat, segments, phase, uv_scale, down=True)

    def disc(self, center, radius, z, mat: int, segments=48, phase=0.0, uv_scale=1.0, down=False):
        """Upward-facing (``down``: downward-facing) disc of ``radius`` at height ``z`` (a cap)."""
        th = phase + np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
        ring = np.stack([center[0] + radius * np.cos(th), center[1] + radius * np.sin(th), np.full(segments, z)], 1)
        verts = np.vstack([[center[0], center[1], z], ring])
        idx = np.arange(segments)
        tris = np.stack([np.zeros(segments, int), 1 + idx, 1 + (idx + 1) % segments], 1)
        if down:
            tris = tris[:, ::-1]
        norms = np.tile([0.0, 0.0, -1.0 if down else 1.0], (len(verts), 1))
        uv = verts[:, :2] / uv_scale
        self.add(verts, tris, norms, uv[tris], mat)

    def build(self) -> TexturedMesh:
        verts, tris, norms, uvs, mats = [], [], [], [], []
        offset = 0
        for v, t, n, uv, m in self._parts:
            verts.append(v)
            tris.append(t + offset)
            norms.append(n)
            uvs.append(uv)
            mats.append(np.full(len(t), m))
            offset += len(v)
        return TexturedMesh(
            vertices=np.vstack(verts),
            triangles=np.vstack(tris),
            normals=np.vstack(norms),
            uvs=np.concatenate(uvs),
            material=np.concatenate(mats),
            textures=np.stack(self._textures),
        )


# ----------------------------------------------------------------------------- user files


UP_AXES = ("auto", "z", "y")
FRONTS = {"+x": 0.0, "+y": 90.0, "-x": 180.0, "-y": -90.0}  # front axis -> its yaw from +x, degrees


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class MeshOptions:
    """How a user mesh file stands in our world (built-in scenes and objects ignore it)."""

    up_axis: str = (
        "auto"  # the file's up axis: z, y, or auto (y for glTF/GLB, whose specification is y-up; z otherwise)
    )
    scale: Positive = 1.0  # metres per file unit
    front: str = "+x"  # objects: the axis (after standing it up) that is the object's front: +x, -x, +y or -y

    def __post_init__(self):
        if self.up_axis not in UP_AXES:
            raise ConfigError(f"up_axis must be one of {', '.join(UP_AXES)}, got {self.up_axis!r}")
        if self.front not in FRONTS:
            raise ConfigError(f"front must be one of {', '.join(FRONTS)}, got {self.front!r}")


def load_mesh(path: str | Path, texture_size: int = 512, up_axis: str | None = None) -> TexturedMesh:
    """Read an OBJ/PLY/GLB/glTF file into a TexturedMesh.

    Textures (per-material images and per-corner UVs) are used when the file has them;
    otherwise vertex colours become a one-texel material per distinct colour band (baked
    per triangle as the mean of its corners), and a mesh with neither is light grey.
    Every texture is resized to ``texture_size`` (a power of two) squared.
    ``up_axis``: 'z' or 'y' (a y-up file is turned into our z-up world); by default 'y' for
    glTF/GLB, whose specification is y-up, and 'z' for OBJ and PLY.
    Raises MeshLoadError naming the file when it is missing, unreadable or has no triangles.
    """
    import open3d as o3d  # local: open3d is only needed for user files

    path = Path(path)
    if not path.is_file():
        raise MeshLoadError(f"mesh file not found: {path}")
    if path.suffix.lower() not in SUPPORTED_SUFFIXES:
        raise MeshLoadError(f"{path}: unsupported mesh format {path.suffix!r}; use one of {SUPPORTED_SUFFIXES}")
    if up_axis in (None, "auto"):
        up_axis = "y" if path.suffix.lower() in (".glb", ".gltf") else "z"
    if up_axis not in ("y", "z"):
        raise MeshLoadError(f"{path}: up_axis must be 'y' or 'z', got {up_axis!r}")
    try:
        m = o3d.io.read_triangle_mesh(str(path), enable_post_processing=False)
    except Exception as err:  # open3d raises RuntimeError on some malformed files
        raise MeshLoadError(f"{path}: cannot be read as a mesh ({err})") from err
    tris = np.asarray(m.triangles)
    verts = np.asarray(m.vertices, dtype=np.float64)
    if len(tris) == 0 or len(verts) == 0:
        raise MeshLoadError(f"{path}: no triangles could be read (malformed or empty mesh file)")
    if not np.isfinite(verts).all():
        raise MeshLoadError(f"{path}: vertices contain NaN or infinite coordinates")
    if tris.min() < 0 or tris.max() >= len(verts):
        raise MeshLoadError(f"{path}: triangle indices out of range")
    a, b, c = (verts[tris[:, k]] for k in range(3))
    if not (np.linalg.norm(np.cross(b - a, c - a), axis=1) > 0).any():
        raise MeshLoadError(f"{path}: every one of its {len(tris)} triangles has zero area (no surface to see)")
    if up_axis == "y":
        verts = verts @ np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]).T
    m.vertices = o3d.utility.Vector3dVector(verts)
    m.compute_vertex_normals()
    normals = np.asarray(m.vertex_normals)

    textures = [np.asarray(t) for t in m.textures]
    textures = [t for t in textures if t.ndim >= 2 and t.size]
    uv = np.asarray(m.triangle_uvs)
    if textures and len(uv) == 3 * len(tris):
        mats = np.asarray(m.triangle_material_ids)
        if len(mats) != len(tris):
            mats = np.zeros(len(tris), int)
        # Some loaders prepend an empty texture for the default material.
        offset = len(m.textures) - len(textures)
        mats = np.clip(mats - offset, 0, len(textures) - 1)
        # open3d hands textures bottom row first (row index = v * height); ours are top row first
        stack = np.stack([_square_rgb(t[::-1], texture_size) for t in textures])
        uvs = uv.reshape(-1, 3, 2)
        return TexturedMesh(vertices=verts, triangles=tris, normals=normals, uvs=uvs, material=mats, textures=stack)

    if m.has_vertex_colors():
        cols = np.asarray(m.vertex_colors)[tris].mean(axis=1)  # [T, 3]
        log.info("%s: no texture, using per-triangle mean vertex colours", path)
    else:
        cols = np.full((len(tris), 3), 0.7)
        log.info("%s: no texture and no vertex colours, using light grey", path)
    # Encode per-triangle colours as texels of a colour palette texture.
    q = np.clip(np.round(cols * 255), 0, 255).astype(np.uint8)
    palette, inverse = np.unique(q, axis=0, return_inverse=True)
    side = 1 << int(np.ceil(np.log2(max(np.sqrt(len(palette)), 1.0))))  # a power of two
    tex = np.zeros((side * side, 3), np.uint8)
    tex[: len(palette)] = palette
    tex = tex.reshape(side, side, 3)
    iy, ix = np.divmod(inverse.ravel(), side)
    centre = np.stack([(ix + 0.5) / side, 1.0 - (iy + 0.5) / side], 1).astype(np.float32)
    uvs = np.repeat(centre[:, None, :], 3, axis=1)
    return TexturedMesh(
        vertices=verts, triangles=tris, normals=normals, uvs=uvs, material=np.zeros(len(tris), int), textures=tex[None]
    )


def _square_rgb(img: np.ndarray, size: int) -> np.ndarray:
    img = np.asarray(img)
    if img.dtype != np.uint8:
        img = np.clip(img * (255.0 if img.max() <= 1.0 else 1.0), 0, 255).astype(np.uint8)
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    img = img[..., :3]
    return cv2.resize(img, (size, size), interpolation=cv2.INTER_AREA)
