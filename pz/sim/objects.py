"""The target objects: four built-in textured rigid objects and user meshes.

Each object is expressed in its own frame O: z up, origin on the floor at the centre of
its footprint, +x its front (the direction it travels in). None of the built-in shapes is
rotationally symmetric, so registration has a unique answer.

Ground truth for the metrics: points uniform by area on the surface, with their texture
colours, of one of two kinds (``GROUND_TRUTHS``), each decided by ray casting: a sample is
kept if at least one viewpoint (``GT_VIEW_*`` below) sees it unoccluded and from its front
side.

- ``outer``: the object's whole outer surface, its underside included, as a model of the
  object holds it (the paper scores against its objects' models): viewpoints on a sphere
  around the object in free space. Only faces buried inside the object (where parts of a
  composite touch) are dropped. No camera above the floor sees the underside, so no method
  reaches 100 %.
- ``visible``: only the surface a camera above the floor can see: viewpoints on the upper
  hemisphere, with an infinite floor at z = 0 as occluder, which also drops the underside.
  Every built-in object's ``visible`` surface can be seen from the agent's camera height at
  1.5-2.5 m (docs/results/2026-12-23-difficulty.md).
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy.spatial import ConvexHull

from ..config import ConfigError
from . import textures as tx
from .mesh import FRONTS, MeshBuilder, MeshLoadError, MeshOptions, TexturedMesh, load_mesh

GT_POINTS = 60_000
GT_VIEW_RADIUS = 2.5  # m, from the object's centre
GT_VIEW_ELEVATIONS_DEG = (10.0, 30.0, 50.0, 70.0, 88.0)  # and, for ``outer``, the same below the horizon
GT_VIEW_AZIMUTHS = 36
GROUND_TRUTHS = ("outer", "visible")


@dataclasses.dataclass(frozen=True, kw_only=True)
class TargetObject:
    """A rigid target in its own frame O.

    footprint: [K, 2] convex polygon containing the mesh's floor projection, counter-clockwise.
    gt_points: [N, 3] ground-truth surface samples in O (of kind ``ground_truth``); gt_colors:
    [N, 3] float32 in [0, 1].
    """

    name: str
    description: str
    mesh: TexturedMesh
    footprint: np.ndarray
    gt_points: np.ndarray
    gt_colors: np.ndarray
    ground_truth: str = "outer"

    @property
    def size(self) -> np.ndarray:
        lo, hi = self.mesh.bounds()
        return hi - lo


def _crate(mb: MeshBuilder):
    wood = mb.material("crate", tx.wood([0.70, 0.46, 0.22], seed=21, planks=5, grain=0.2))
    dark = mb.material("crate_lid", tx.wood([0.46, 0.28, 0.14], seed=22, planks=3))
    mb.box((-0.32, -0.22, 0.0), (0.32, 0.22, 0.38), wood, uv_scale=0.5)
    mb.box((-0.30, -0.20, 0.38), (0.02, 0.10, 0.55), dark, uv_scale=0.4)  # smaller chest on top, off-centre
    return "crate", "wooden crate with a smaller dark chest on top, off-centre (0.64 x 0.44 x 0.55 m)"


def _armchair(mb: MeshBuilder):
    blue = mb.material("armchair", tx.fabric([0.18, 0.32, 0.66], seed=23, weave=40))
    light = mb.material("cushion", tx.fabric([0.66, 0.74, 0.90], seed=24, weave=56))
    mb.box((-0.36, -0.38, 0.0), (0.36, 0.38, 0.40), blue, uv_scale=0.5)  # base
    mb.box((-0.36, -0.38, 0.40), (-0.14, 0.38, 0.88), blue, uv_scale=0.5)  # back rest (at -x)
    mb.box((-0.14, -0.38, 0.40), (0.36, -0.24, 0.62), blue, uv_scale=0.5)  # right arm
    mb.box((-0.14, 0.24, 0.40), (0.36, 0.38, 0.62), blue, uv_scale=0.5)  # left arm
    mb.box((-0.14, -0.24, 0.40), (0.33, 0.24, 0.50), light, uv_scale=0.4)  # cushion
    return "armchair", "blue fabric armchair with a light cushion, concave seat (0.72 x 0.76 x 0.88 m)"


def _robot(mb: MeshBuilder):
    body = mb.material("robot", tx.panels([0.85, 0.87, 0.84], [0.12, 0.62, 0.25], seed=25))
    green = mb.material("robot_green", tx.panels([0.16, 0.58, 0.26], [0.95, 0.85, 0.10], seed=26, n=2))
    mb.revolve([(0.22, 0.0), (0.22, 0.06), (0.20, 0.40), (0.16, 0.50)], body, 40, (0.0, 0.0), uv_scale=0.6,
               bottom_cap=True)
    mb.box((-0.10, -0.12, 0.50), (0.12, 0.12, 0.70), green, uv_scale=0.3)  # head
    mb.box((0.12, -0.05, 0.56), (0.20, 0.05, 0.64), body, uv_scale=0.2)  # camera snout
    mb.box((-0.06, 0.22, 0.0), (0.10, 0.30, 0.46), green, uv_scale=0.3)  # side arm, down to the floor
    return "robot", "white-and-green service robot: round body, square head, side arm (0.52 x 0.52 x 0.70 m)"


def _jug(mb: MeshBuilder):
    glaze = mb.material("jug", tx.painted([0.95, 0.80, 0.18], [0.75, 0.15, 0.12], seed=27, bands=4))
    red = mb.material("jug_handle", tx.painted([0.75, 0.15, 0.12], [0.95, 0.80, 0.18], seed=28, bands=2))
    prof = [(0.14, 0.0), (0.17, 0.05), (0.21, 0.18), (0.22, 0.28), (0.19, 0.40), (0.13, 0.50), (0.12, 0.58),
            (0.15, 0.62)]
    mb.revolve(prof, glaze, 48, (0.0, 0.0), uv_scale=0.7, bottom_cap=True)
    mb.box((-0.30, -0.04, 0.0), (-0.16, 0.04, 0.52), red, uv_scale=0.3)  # handle as a solid pillar at -x
    mb.box((0.12, -0.05, 0.54), (0.22, 0.05, 0.60), red, uv_scale=0.2)  # spout at +x
    return "jug", "yellow ceramic jug with red painted bands, spout and handle (0.52 x 0.44 x 0.62 m)"


OBJECTS: dict[str, Callable[[MeshBuilder], tuple[str, str]]] = {
    "crate": _crate,
    "armchair": _armchair,
    "robot": _robot,
    "jug": _jug,
}


def footprint_of(mesh: TexturedMesh, directions: int = 16) -> np.ndarray:
    """A convex polygon [K <= directions, 2], counter-clockwise, containing the floor projection.

    The intersection of the projection's supporting half-planes in ``directions`` evenly
    spaced directions: it contains the convex hull (collisions stay conservative) and is
    at most 1 / cos(pi / directions) - 1 (2 % for 16) larger, with few vertices so that
    collision tests stay cheap.
    """
    xy = mesh.vertices[:, :2]
    hull = xy[ConvexHull(xy).vertices]
    th = np.arange(directions) * 2.0 * np.pi / directions
    u = np.stack([np.cos(th), np.sin(th)], 1)  # [D, 2] outward normals
    h = (hull @ u.T).max(axis=0)  # [D] support values
    verts = []
    for k in range(directions):
        j = (k + 1) % directions
        A = np.array([u[k], u[j]])
        verts.append(np.linalg.solve(A, [h[k], h[j]]))
    verts = np.array(verts)
    keep = np.linalg.norm(verts - np.roll(verts, 1, axis=0), axis=1) > 1e-9
    return verts[keep]


def check_ground_truth(kind: str) -> str:
    """``kind`` if it is one of ``GROUND_TRUTHS``, else a ConfigError that lists them."""
    if kind not in GROUND_TRUTHS:
        raise ConfigError(f"unknown ground truth {kind!r}; valid: {', '.join(GROUND_TRUTHS)}")
    return kind


def raycasting_scene(mesh: TexturedMesh, floor: bool):
    """Open3D's ray-casting scene of ``mesh``, with an infinite floor at z = 0 if ``floor``."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(mesh.triangles.astype(np.uint32)))
    if floor:
        big = 100.0
        scene.add_triangles(o3d.core.Tensor(np.array([[-big, -big, 0], [big, -big, 0], [big, big, 0], [-big, big, 0]],
                                                     np.float32)),
                            o3d.core.Tensor(np.array([[0, 1, 2], [0, 2, 3]], np.uint32)))
    return scene


def seen_from(scene, points: np.ndarray, normals: np.ndarray, views) -> np.ndarray:
    """[N] bool: each of ``points`` seen from its front side, unoccluded in ``scene``, from at
    least one of ``views`` ([V, 3] camera centres)."""
    import open3d as o3d

    seen = np.zeros(len(points), bool)
    for o in views:
        todo = np.flatnonzero(~seen & (np.sum((o - points) * normals, axis=1) > 0))
        if not len(todo):
            continue
        d = points[todo] - o
        rays = np.hstack([np.broadcast_to(o, d.shape), d]).astype(np.float32)
        t = scene.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()
        tol = 2e-3 / np.linalg.norm(d, axis=1)  # 2 mm along the ray
        seen[todo[t >= 1.0 - tol]] = True
    return seen


def ground_truth_views(mesh: TexturedMesh, ground_truth: str) -> np.ndarray:
    """[V, 3] the viewpoints that decide the ground truth of kind ``ground_truth``: the upper
    hemisphere (``visible``), or the whole sphere (``outer``), at ``GT_VIEW_RADIUS`` around the
    object's centre."""
    outer = check_ground_truth(ground_truth) == "outer"
    lo, hi = mesh.bounds()
    centre = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (hi[2] - lo[2]) / 2])
    elevations = list(GT_VIEW_ELEVATIONS_DEG) + ([-e for e in GT_VIEW_ELEVATIONS_DEG] if outer else [])
    views = []
    for el in np.radians(elevations):
        for az in np.linspace(0, 2 * np.pi, GT_VIEW_AZIMUTHS, endpoint=False):
            views.append(
                centre + GT_VIEW_RADIUS * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
            )
    return np.array(views)


def ground_truth_samples(mesh: TexturedMesh, n: int, seed: int = 0, ground_truth: str = "outer"):
    """(points [n, 3], colours [n, 3]) uniform by area over the surface of kind ``ground_truth``.

    Seen: from ``GT_VIEW_AZIMUTHS`` x len(``GT_VIEW_ELEVATIONS_DEG``) viewpoints at
    ``GT_VIEW_RADIUS`` around the object, with an infinite floor at z = 0 as occluder
    (``ground_truth="visible"``), or from twice as many on the whole sphere with no floor
    (``"outer"``). Candidates are drawn in rounds until ``n`` seen ones are found.
    """
    views = ground_truth_views(mesh, ground_truth)
    scene = raycasting_scene(mesh, floor=ground_truth == "visible")
    rng = np.random.default_rng(seed)
    pts_all, cols_all = [], []
    need, round_ = n, 0
    while need > 0:
        m = int(need * 1.3) + 1000
        pts, cols, nrm, _ = mesh.sample_surface(m, rng)
        seen = seen_from(scene, pts, nrm, views)
        pts_all.append(pts[seen])
        cols_all.append(cols[seen])
        need -= int(seen.sum())
        round_ += 1
        if round_ > 20:
            raise MeshLoadError("object surface: almost nothing is visible from the ground-truth viewpoints")
    return np.vstack(pts_all)[:n], np.vstack(cols_all)[:n]


def seen_share(name_or_path: str, tau: float = 0.01, options: MeshOptions = MeshOptions()) -> float:
    """The share of an object's ``outer`` ground truth within ``tau`` of its ``visible`` one: the
    most coverage any method can reach against the outer ground truth."""
    from scipy.spatial import cKDTree

    outer = load_object(name_or_path, options=options, ground_truth="outer")
    visible = load_object(name_or_path, options=options, ground_truth="visible")
    d, _ = cKDTree(visible.gt_points).query(outer.gt_points, distance_upper_bound=tau)
    return float(np.mean(d <= tau))


def _make(name: str, description: str, mesh: TexturedMesh, n_gt: int, ground_truth: str) -> TargetObject:
    pts, cols = ground_truth_samples(mesh, n_gt, ground_truth=ground_truth)
    return TargetObject(
        name=name,
        description=description,
        mesh=mesh,
        footprint=footprint_of(mesh),
        gt_points=pts,
        gt_colors=cols.astype(np.float32),
        ground_truth=ground_truth,
    )


@functools.cache
def builtin_object(name: str, n_gt: int = GT_POINTS, ground_truth: str = "outer") -> TargetObject:
    if name not in OBJECTS:
        raise ConfigError(f"unknown object {name!r}; built-in objects: {sorted(OBJECTS)} (or a mesh file path)")
    check_ground_truth(ground_truth)
    mb = MeshBuilder(256)
    label, description = OBJECTS[name](mb)
    return _make(label, description, mb.build(), n_gt, ground_truth)


def load_object(name_or_path: str, n_gt: int = GT_POINTS, options: MeshOptions = MeshOptions(),
                ground_truth: str = "outer") -> TargetObject:
    """A built-in object by name, or a user mesh (OBJ/PLY/GLB) as a target object, with the
    ground truth of kind ``ground_truth`` (``GROUND_TRUTHS``).

    The user mesh is stood up (``options.up_axis``), scaled by ``options.scale``, turned so
    that ``options.front`` becomes +x, then moved so that its lowest point rests on the floor
    and its footprint's bounding-box centre is at the origin.
    """
    check_ground_truth(ground_truth)
    if name_or_path in OBJECTS:
        return builtin_object(name_or_path, n_gt, ground_truth)
    path = Path(name_or_path)
    if path.suffix == "" and not path.exists():
        raise ConfigError(f"unknown object {name_or_path!r}; built-in objects: {sorted(OBJECTS)} (or a mesh file path)")
    mesh = load_mesh(path, up_axis=options.up_axis)
    mesh = dataclasses.replace(mesh, vertices=mesh.vertices * options.scale)
    yaw = -np.radians(FRONTS[options.front])  # turns the front axis onto +x
    turn = np.eye(4)
    turn[:2, :2] = [[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]]
    mesh = mesh.transformed(turn)
    lo, hi = mesh.bounds()
    shift = np.eye(4)
    shift[:3, 3] = [-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]]
    mesh = mesh.transformed(shift)
    size = hi - lo
    if size.max() > 3.0 or size.max() < 0.05:
        raise MeshLoadError(f"{path}: object size {np.round(size, 3).tolist()} m is implausible; set scale")
    return _make(path.stem, f"user mesh {path}", mesh, n_gt, ground_truth)
