"""The inputs of the splatting functions: a Gaussian set and a pinhole camera, checked at the boundary.

Conventions: ``T_cam_world`` maps world points into the camera frame (OpenCV axes: x right,
y down, z forward); pixel (u, v) has its centre at integer coordinates, as our intrinsics
``K`` assume. Colours are plain RGB in [0, 1] (no spherical harmonics).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

PARAM_BLOCKS = ("means", "quats", "log_scales", "opacity_logits", "rgb")


@dataclasses.dataclass(kw_only=True)
class Gaussians:
    """N Gaussians; float32 arrays.

    means:          [N, 3] centres, world frame, metres
    quats:          [N, 4] rotations as (w, x, y, z), need not be unit (normalised inside)
    log_scales:     [N, 3] log standard deviations along the rotated axes, or [N, 1] isotropic
    opacity_logits: [N]    opacity = sigmoid(logit)
    rgb:            [N, 3] colour
    """

    means: np.ndarray
    quats: np.ndarray
    log_scales: np.ndarray
    opacity_logits: np.ndarray
    rgb: np.ndarray

    def __post_init__(self):
        n = None
        for name, width in (("means", 3), ("quats", 4), ("log_scales", None), ("opacity_logits", 0), ("rgb", 3)):
            a = np.asarray(getattr(self, name))
            if not np.issubdtype(a.dtype, np.floating):
                raise TypeError(f"Gaussians.{name} must be floating point, got {a.dtype}")
            a = np.ascontiguousarray(a, dtype=np.float32)
            if width == 0:
                ok = a.ndim == 1
            elif width is None:
                ok = a.ndim == 2 and a.shape[1] in (1, 3)
            else:
                ok = a.ndim == 2 and a.shape[1] == width
            if not ok:
                want = {0: "[N]", None: "[N, 3] or [N, 1]"}.get(width, f"[N, {width}]")
                raise ValueError(f"Gaussians.{name} must be {want}, got shape {a.shape}")
            if n is None:
                n = len(a)
            elif len(a) != n:
                raise ValueError(f"Gaussians.{name} has {len(a)} rows, expected {n}")
            if not np.isfinite(a).all():
                raise ValueError(f"Gaussians.{name} contains NaN or infinite values")
            setattr(self, name, a)
        if n and (np.linalg.norm(self.quats, axis=1) < 1e-12).any():
            raise ValueError("Gaussians.quats contains a zero quaternion")

    def __len__(self) -> int:
        return len(self.means)

    @property
    def isotropic(self) -> bool:
        return self.log_scales.shape[1] == 1

    @property
    def n_params(self) -> int:
        """Parameters per Gaussian: 3 + 4 + (3 or 1) + 1 + 3."""
        return 3 + 4 + self.log_scales.shape[1] + 1 + 3

    def flat(self) -> np.ndarray:
        """[N, n_params] all parameters side by side, in ``PARAM_BLOCKS`` order."""
        return np.concatenate([self.means, self.quats, self.log_scales, self.opacity_logits[:, None], self.rgb], 1)


@dataclasses.dataclass(kw_only=True)
class GaussianGrads:
    """Gradients of a loss with respect to each parameter block of a Gaussians set (same shapes)."""

    means: np.ndarray
    quats: np.ndarray
    log_scales: np.ndarray
    opacity_logits: np.ndarray
    rgb: np.ndarray

    @classmethod
    def from_flat(cls, flat: np.ndarray, isotropic: bool) -> GaussianGrads:
        s = 1 if isotropic else 3
        return cls(means=flat[:, :3], quats=flat[:, 3:7], log_scales=flat[:, 7:7 + s], opacity_logits=flat[:, 7 + s],
                   rgb=flat[:, 8 + s:11 + s])

    def flat(self) -> np.ndarray:
        return np.concatenate([self.means, self.quats, self.log_scales, self.opacity_logits[:, None], self.rgb], 1)


@dataclasses.dataclass(kw_only=True)
class Camera:
    """A pinhole camera."""

    K: np.ndarray  # [3, 3] intrinsics
    T_cam_world: np.ndarray  # [4, 4]
    width: int
    height: int
    near: float = 0.01  # Gaussians nearer than this (camera z) are dropped, metres
    far: float = 100.0  # and farther than this

    def __post_init__(self):
        self.K = np.asarray(self.K, dtype=np.float64)
        self.T_cam_world = np.asarray(self.T_cam_world, dtype=np.float64)
        if self.K.shape != (3, 3) or self.T_cam_world.shape != (4, 4):
            raise ValueError(f"Camera: K must be [3, 3] and T_cam_world [4, 4], got {self.K.shape}, "
                             f"{self.T_cam_world.shape}")
        check_intrinsics(self.K, "Camera: K")
        check_rigid(self.T_cam_world, "Camera: T_cam_world")
        if int(self.width) < 1 or int(self.height) < 1:
            raise ValueError(f"Camera: image size must be positive, got {self.width}x{self.height}")
        if not (math.isfinite(self.near) and math.isfinite(self.far) and 0 < self.near < self.far):
            raise ValueError(f"Camera: need 0 < near < far, got {self.near}, {self.far}")
        self.width, self.height = int(self.width), int(self.height)


@dataclasses.dataclass(kw_only=True)
class RenderResult:
    """rgb [H, W, 3]; depth [H, W] = sum of w_i z_i (not divided by alpha, as in SplaTAM);
    alpha [H, W] = 1 - transmittance (the silhouette)."""

    rgb: np.ndarray
    depth: np.ndarray
    alpha: np.ndarray
    frame: object = dataclasses.field(default=None, repr=False)  # the pass's internals, for the backward


def check_intrinsics(K, name: str = "K") -> np.ndarray:
    """A pinhole K [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with finite entries and positive focal
    lengths, or ValueError: a NaN renders nothing and a negative focal length a mirrored image."""
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3):
        raise ValueError(f"{name} must be a 3x3 matrix, got shape {K.shape}")
    if not np.isfinite(K).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"{name}: focal lengths must be positive, got fx = {K[0, 0]:g}, fy = {K[1, 1]:g}")
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise ValueError(f"{name}: the bottom row must be [0, 0, 1] and K[1, 0] zero, got {K.tolist()}")
    return K


def check_rigid(T, name: str = "T", tol: float = 1e-6) -> np.ndarray:
    """A 4x4 rigid transform (finite, rotation block orthonormal with determinant +1, last row
    [0, 0, 0, 1]), or ValueError naming what is wrong."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must be a 4x4 matrix, got shape {T.shape}")
    if not np.isfinite(T).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    if np.abs(T[3] - (0.0, 0.0, 0.0, 1.0)).max() > tol:
        raise ValueError(f"{name}: the last row must be [0, 0, 0, 1], got {T[3].tolist()}")
    R = T[:3, :3]
    if np.abs(R.T @ R - np.eye(3)).max() > tol or np.linalg.det(R) < 0:
        raise ValueError(f"{name}: the rotation block is not a rotation (orthonormal, determinant +1)")
    return T
