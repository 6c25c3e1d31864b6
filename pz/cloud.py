"""The object's point cloud P in its own frame O: a voxel grid that carries colour.

Each occupied voxel keeps the running mean of the points that fell into it and of their
colours, so memory is bounded by the object's surface area over the voxel size squared
(about 10^5 voxels for a 0.8 m object at 5 mm), however long the capture. Points from a
frame are merged all at once: P <- P U T_align P_hat.
"""

from __future__ import annotations

import numpy as np

_BITS = 21  # per axis: voxel indices in [-2^20, 2^20), +-5 km at 5 mm
_OFFSET = 1 << (_BITS - 1)


def voxel_keys(points: np.ndarray, voxel: float) -> np.ndarray:
    """One int64 key per point [N] naming its voxel of side ``voxel`` metres."""
    idx = np.floor(points / voxel).astype(np.int64) + _OFFSET
    if (idx < 0).any() or (idx >= 1 << _BITS).any():
        raise ValueError(f"points farther than {_OFFSET * voxel:.0f} m from the origin")
    return (idx[:, 0] << (2 * _BITS)) | (idx[:, 1] << _BITS) | idx[:, 2]


def neighbour_offsets() -> np.ndarray:
    """Key offsets [27] from a voxel's key to its own and its 26 neighbours' keys (for voxels not
    on the very edge of the +-5 km that ``voxel_keys`` accepts)."""
    d = np.array([-1, 0, 1], np.int64)
    dx, dy, dz = np.meshgrid(d, d, d, indexing="ij")
    return ((dx << (2 * _BITS)) + (dy << _BITS) + dz).ravel()


class CellSet:
    """The cells of side ``cell`` that hold some points, and their 26 neighbours, as a dense
    boolean grid over their bounding box: one lookup per query point, where testing keys
    against ``neighbour_offsets`` around ``voxel_keys`` needs a sort (the same cells)."""

    def __init__(self, points: np.ndarray, cell: float):
        idx = np.floor(np.asarray(points, np.float64) / cell).astype(np.int64)
        self.cell = float(cell)
        if not len(idx):
            self.lo, self.grid = np.zeros(3, np.int64), np.zeros((0, 0, 0), bool)
            return
        self.lo = idx.min(0) - 1  # one cell of margin for the neighbours
        grid = np.zeros(idx.max(0) - self.lo + 2, bool)
        grid[tuple((idx - self.lo).T)] = True
        for axis in range(3):  # the 3x3x3 dilation as three 3-cell ones (separable; far cheaper on a large box)
            lo, hi = [slice(None)] * 3, [slice(None)] * 3
            lo[axis], hi[axis] = slice(None, -1), slice(1, None)
            out = grid.copy()
            out[tuple(hi)] |= grid[tuple(lo)]
            out[tuple(lo)] |= grid[tuple(hi)]
            grid = out
        self.grid = grid

    def contains(self, points: np.ndarray) -> np.ndarray:
        """[N] bool: the point [N, 3] lies in one of the set's cells."""
        idx = np.floor(np.asarray(points, np.float64) / self.cell).astype(np.int64) - self.lo
        if not self.grid.size:
            return np.zeros(len(idx), bool)
        nx, ny, nz = self.grid.shape
        inside = (idx.view(np.uint64) < np.array([nx, ny, nz], np.uint64)).all(-1)  # a negative index wraps high
        flat = (idx[:, 0] * ny + idx[:, 1]) * nz + idx[:, 2]
        return np.take(self.grid.ravel(), np.where(inside, flat, 0)) & inside


class VoxelCloud:
    """Points and colours averaged per voxel; ``points``/``colors`` are the voxels' means."""

    def __init__(self, voxel: float = 0.005):
        if not voxel > 0:
            raise ValueError(f"voxel size must be positive, got {voxel}")
        self.voxel = float(voxel)
        self._keys = np.zeros(0, np.int64)  # sorted
        self._sum_p = np.zeros((0, 3))
        self._sum_c = np.zeros((0, 3))
        self._count = np.zeros(0, np.int64)
        self._stamp = np.zeros(0, np.int64)  # the version whose merge last changed each voxel
        self.version = 0  # counts the non-empty merges (each adds a voxel or moves a mean): P unchanged while it is

    def __len__(self) -> int:
        return len(self._keys)

    @property
    def points(self) -> np.ndarray:
        """[V, 3] float64, the mean point of each voxel, metres."""
        return self._sum_p / self._count[:, None]

    @property
    def colors(self) -> np.ndarray:
        """[V, 3] float32 in [0, 1]."""
        return (self._sum_c / self._count[:, None]).astype(np.float32)

    @property
    def counts(self) -> np.ndarray:
        return self._count.copy()

    @property
    def keys(self) -> np.ndarray:
        """[V] int64, each voxel's key (``voxel_keys``), sorted; rows match ``points``."""
        return self._keys.copy()

    def changed_since(self, version: int) -> np.ndarray:
        """The rows [K] of the voxels that a merge after ``version`` added or moved. A voxel
        never leaves P, and one that no merge touched keeps its mean."""
        return np.flatnonzero(self._stamp > version)

    def add(self, points: np.ndarray, colors: np.ndarray) -> int:
        """Merge points [N, 3] with colours [N, 3]; returns how many voxels were new."""
        points = np.asarray(points, dtype=np.float64)
        colors = np.asarray(colors, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or colors.shape != points.shape:
            raise ValueError(f"points and colors must both be [N, 3], got {points.shape}, {colors.shape}")
        if not (np.isfinite(points).all() and np.isfinite(colors).all()):
            raise ValueError("points or colors contain NaN or infinite values")
        if not len(points):
            return 0
        self.version += 1
        keys, inv = np.unique(voxel_keys(points, self.voxel), return_inverse=True)
        sum_p = np.stack([np.bincount(inv, points[:, i], len(keys)) for i in range(3)], 1)
        sum_c = np.stack([np.bincount(inv, colors[:, i], len(keys)) for i in range(3)], 1)
        count = np.bincount(inv, minlength=len(keys))
        pos = np.searchsorted(self._keys, keys)
        found = pos < len(self._keys)
        found[found] = self._keys[pos[found]] == keys[found]
        old = pos[found]
        self._sum_p[old] += sum_p[found]
        self._sum_c[old] += sum_c[found]
        self._count[old] += count[found]
        self._stamp[old] = self.version
        new = ~found
        if new.any():
            keys_all = np.concatenate([self._keys, keys[new]])
            order = np.argsort(keys_all, kind="stable")
            self._keys = keys_all[order]
            self._sum_p = np.concatenate([self._sum_p, sum_p[new]])[order]
            self._sum_c = np.concatenate([self._sum_c, sum_c[new]])[order]
            self._count = np.concatenate([self._count, count[new]])[order]
            self._stamp = np.concatenate([self._stamp, np.full(int(new.sum()), self.version)])[order]
        return int(new.sum())
