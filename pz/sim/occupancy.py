"""A 2D occupancy grid of the floor, derived from the scene mesh by vertical ray casting.

A cell is free when every one of its sub-sample rays, cast straight down from the top of
the obstacle band, first meets an upward-facing surface at floor height. It is occupied
when a ray meets anything inside the band (a table top, a wall, a shelf), meets a
downward-facing face (the ray started inside a closed solid) or meets nothing at all
(outside the building). Collision tests are conservative: each occupied cell counts as
a disc of radius half its diagonal around its centre.
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
from scipy import ndimage

from .mesh import TexturedMesh


@dataclasses.dataclass(frozen=True, kw_only=True)
class OccupancyGrid:
    """occupied: [ny, nx] bool; cell (iy, ix) has centre origin + ((ix, iy) + 0.5) * resolution."""

    occupied: np.ndarray
    origin: np.ndarray  # [2] world xy of the grid's lower-left corner, metres
    resolution: float  # metres per cell

    @property
    def shape(self) -> tuple[int, int]:
        return self.occupied.shape

    @property
    def half_diagonal(self) -> float:
        return self.resolution * np.sqrt(0.5)

    def cell_of(self, xy: np.ndarray) -> np.ndarray:
        """Integer (ix, iy) [N, 2] of world points [N, 2] (may lie outside the grid)."""
        return np.floor((np.asarray(xy) - self.origin) / self.resolution).astype(np.int64)

    def centres(self, ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
        return self.origin + (np.stack([ix, iy], -1) + 0.5) * self.resolution

    def is_occupied_cell(self, ix: np.ndarray, iy: np.ndarray) -> np.ndarray:
        """Occupancy of cells; cells off the grid count as occupied."""
        ny, nx = self.occupied.shape
        inside = (ix >= 0) & (iy >= 0) & (ix < nx) & (iy < ny)
        out = np.ones(np.shape(ix), bool)
        out[inside] = self.occupied[iy[inside], ix[inside]]
        return out

    def _window(self, lo: np.ndarray, hi: np.ndarray):
        (ix0, iy0), (ix1, iy1) = self.cell_of(lo[None])[0], self.cell_of(hi[None])[0]
        ix, iy = np.meshgrid(np.arange(ix0, ix1 + 1), np.arange(iy0, iy1 + 1))
        ix, iy = ix.ravel(), iy.ravel()
        occ = self.is_occupied_cell(ix, iy)
        return self.centres(ix[occ], iy[occ])

    @functools.cached_property
    def _clear(self) -> np.ndarray:
        return ndimage.distance_transform_edt(~self.occupied) * self.resolution

    def surely_free(self, xy, radius: float) -> bool:
        """Quick accept: a disc of ``radius`` at ``xy`` is far from every occupied cell.

        The clearance c of the cell holding xy bounds the distance from xy to any occupied
        centre from below by c - hd; the exact tests need that distance >= radius + hd.
        """
        ix, iy = self.cell_of(np.asarray(xy, float)[None])[0]
        ny, nx = self.occupied.shape
        if not (0 <= ix < nx and 0 <= iy < ny):
            return False
        return bool(self._clear[iy, ix] >= radius + 2.0 * self.half_diagonal)

    def disc_collides(self, xy, radius: float) -> bool:
        """True if a disc of ``radius`` at ``xy`` touches an occupied cell."""
        xy = np.asarray(xy, float)
        if self.surely_free(xy, radius):
            return False
        reach = radius + self.half_diagonal
        c = self._window(xy - reach, xy + reach)
        return bool(len(c)) and bool((np.sum((c - xy) ** 2, axis=1) < reach * reach).any())

    def polygons_collide(self, poly: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        """[P] bool: does the convex CCW polygon [K, 2] moved by each offset [P, 2] touch an occupied cell.

        "Touch" here: an occupied cell centre lies inside the polygon with every edge pushed
        out by the half diagonal, a superset of "within half a diagonal of the polygon", so
        the test stays conservative.
        """
        hd = self.half_diagonal
        offsets = np.asarray(offsets, float).reshape(-1, 2)
        lo, hi = poly.min(0), poly.max(0)
        centre = 0.5 * (lo + hi)
        rho = float(np.sqrt(((poly - centre) ** 2).sum(1).max()))
        out = np.zeros(len(offsets), bool)
        cells = self.cell_of(centre + offsets)
        ny, nx = self.occupied.shape
        inside = (cells[:, 0] >= 0) & (cells[:, 1] >= 0) & (cells[:, 0] < nx) & (cells[:, 1] < ny)
        clear = np.zeros(len(offsets))
        clear[inside] = self._clear[cells[inside, 1], cells[inside, 0]]
        todo = np.flatnonzero(clear < rho + 2.0 * hd)
        if not len(todo):
            return out
        t = offsets[todo]
        mid = 0.5 * (t.min(0) + t.max(0))
        spread = float(np.linalg.norm(t - mid, axis=1).max())
        idx = self._occupied_tree.query_ball_point(centre + mid, rho + hd * 1.5 + spread)
        if (~inside[todo]).any():
            out[todo[~inside[todo]]] = True  # off the grid counts as occupied
        if not len(idx):
            return out
        c = self._occupied_centres[idx]  # [M, 2]
        e = np.concatenate([poly[1:], poly[:1]]) - poly
        n = np.stack([e[:, 1], -e[:, 0]], 1) / np.linalg.norm(e, axis=1, keepdims=True)  # outward normals [K, 2]
        h = np.einsum("kd,kd->k", poly, n) + hd  # pushed-out support values [K]
        # inside[p, m] iff for all k: (c_m - t_p) . n_k <= h_k
        hit = ((c @ n.T)[None, :, :] - (t @ n.T)[:, None, :] <= h).all(axis=2).any(axis=1)
        out[todo] |= hit
        return out

    @functools.cached_property
    def _occupied_centres(self) -> np.ndarray:
        iy, ix = np.nonzero(self.occupied)
        return self.centres(ix, iy)

    @functools.cached_property
    def _occupied_tree(self):
        from scipy.spatial import cKDTree

        return cKDTree(self._occupied_centres)

    def clearance(self) -> np.ndarray:
        """[ny, nx] distance (m) from each cell centre to the nearest occupied cell centre (computed once)."""
        return self._clear

    def free_area(self) -> float:
        return float((~self.occupied).sum()) * self.resolution**2


def point_polygon_distance(p: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Euclidean distance [N] from points [N, 2] to a convex CCW polygon [K, 2]; 0 inside."""
    a = poly
    e = np.concatenate([poly[1:], poly[:1]]) - a  # [K, 2] edges
    ap = p[:, None, :] - a[None]  # [N, K, 2]
    t = np.clip(np.sum(ap * e, -1) / np.maximum(np.sum(e * e, -1), 1e-18), 0.0, 1.0)
    d = np.linalg.norm(ap - t[..., None] * e, axis=-1).min(axis=1)
    cross = e[None, :, 0] * ap[..., 1] - e[None, :, 1] * ap[..., 0]
    inside = (cross >= 0).all(axis=1)
    return np.where(inside, 0.0, d)


def occupancy_from_mesh(
    mesh: TexturedMesh,
    resolution: float = 0.05,
    floor_z: float = 0.0,
    band_top: float = 1.5,
    floor_tol: float = 0.03,
    subsamples: int = 3,
) -> OccupancyGrid:
    """Cast ``subsamples``^2 vertical rays per cell from ``band_top`` down onto ``mesh``."""
    import open3d as o3d

    lo, hi = mesh.bounds()
    origin = np.floor(lo[:2] / resolution) * resolution - resolution
    nx, ny = (np.ceil((hi[:2] - origin) / resolution).astype(int) + 1).tolist()
    off = (np.arange(subsamples) + 0.5) / subsamples
    ix, iy, ou, ov = np.meshgrid(np.arange(nx), np.arange(ny), off, off, indexing="ij")
    x = origin[0] + (ix + ou) * resolution
    y = origin[1] + (iy + ov) * resolution
    n = x.size
    rays = np.zeros((n, 6), np.float32)
    rays[:, 0], rays[:, 1], rays[:, 2] = x.ravel(), y.ravel(), band_top
    rays[:, 5] = -1.0
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(mesh.vertices.astype(np.float32)), o3d.core.Tensor(mesh.triangles.astype(np.uint32))
    )
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    t = hit["t_hit"].numpy()
    nz = hit["primitive_normals"].numpy()[:, 2]
    z = band_top - t
    free = np.isfinite(t) & (np.abs(z - floor_z) <= floor_tol) & (nz > 0.5)
    free = free.reshape(nx, ny, subsamples * subsamples).all(axis=2)
    return OccupancyGrid(occupied=~free.T.copy(), origin=origin, resolution=resolution)
