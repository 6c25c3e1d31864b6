"""Perception: a masked RGB-D frame to the object's points in the camera frame, and the
object frame chosen at the first detection.

A frame is a detection only when enough of the mask has valid depth; anything less
(an empty or tiny mask, NaN or zero depth, an object cut to a sliver at the image edge)
gives ``None``, and the step goes on without a measurement.
"""

from __future__ import annotations

import dataclasses
from typing import Annotated

import numpy as np

from .config import ConfigError, Domain, NonNegative, NonNegativeInt, Positive, checked


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class PerceptionConfig:
    """What counts as a detection."""

    min_points: Annotated[int, Domain(3)] = 300  # valid masked pixels needed for a detection
    erode_px: NonNegativeInt = 1  # mask pixels this close to the mask's edge are dropped (mixed depth there)
    min_depth: NonNegative = 0.1  # nearer depths are ignored, metres
    max_depth: Positive = 6.0  # farther depths are ignored, metres

    def __post_init__(self):
        if not self.min_depth < self.max_depth:
            raise ConfigError(f"perception: need min_depth < max_depth, got {self.min_depth}, {self.max_depth}")


@dataclasses.dataclass(kw_only=True)
class Detection:
    """The object's valid pixels of one frame, back-projected."""

    points_cam: np.ndarray  # [M, 3] float64, camera frame, metres
    colors: np.ndarray  # [M, 3] float32 in [0, 1]
    uv: np.ndarray  # [M, 2] int32 (column, row)
    mask: np.ndarray  # [H, W] bool, the mask as given (before erosion and depth checks)

    def __len__(self) -> int:
        return len(self.points_cam)


def backproject(depth: np.ndarray, K: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Camera-frame points [M, 3] of pixels uv [M, 2] (column, row) at their z-depths."""
    z = depth[uv[:, 1], uv[:, 0]].astype(np.float64)
    x = (uv[:, 0] - K[0, 2]) / K[0, 0] * z
    y = (uv[:, 1] - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], 1)


def _erode(mask: np.ndarray, px: int) -> np.ndarray:
    if px == 0:
        return mask
    import cv2

    kernel = np.ones((2 * px + 1, 2 * px + 1), np.uint8)
    # pixels outside the image count as object, so an object cut by the border keeps its edge pixels
    return cv2.erode(mask.astype(np.uint8), kernel, borderType=cv2.BORDER_REPLICATE).astype(bool)


def check_frame(rgb, depth, mask, K) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The frame as the mapper reads it, or ValueError naming what is off: rgb [H, W, 3] uint8
    (0-255), depth [H, W] floating-point metres (0 or NaN invalid), mask [H, W] bool, K a
    pinhole intrinsics matrix. Other types are refused rather than guessed: float RGB in [0, 1]
    would come out 255 times too dark, and uint16 millimetres would lie beyond every depth limit."""
    from render.types import check_intrinsics

    rgb, depth, mask = np.asarray(rgb), np.asarray(depth), np.asarray(mask)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        hint = " (float RGB in [0, 1]: (rgb * 255).round().astype(np.uint8))" if rgb.dtype.kind == "f" else ""
        raise ValueError(f"rgb must be an [H, W, 3] uint8 array (0-255), got {rgb.dtype} {rgb.shape}{hint}")
    if depth.ndim != 2 or depth.dtype.kind != "f":
        hint = (" (integer depth such as uint16 millimetres: depth.astype(np.float32) / 1000)"
                if depth.dtype.kind in "iu" else "")
        raise ValueError(f"depth must be an [H, W] floating-point array in metres, got {depth.dtype} "
                         f"{depth.shape}{hint}")
    if mask.dtype != bool:
        if mask.dtype.kind not in "iu" or not np.isin(mask, (0, 1)).all():
            raise ValueError(f"mask must be an [H, W] bool array (or 0/1 integers), got {mask.dtype} {mask.shape}")
        mask = mask.astype(bool)
    if depth.shape != mask.shape or rgb.shape[:2] != mask.shape:
        raise ValueError(f"rgb {rgb.shape}, depth {depth.shape} and mask {mask.shape} disagree in size")
    check_intrinsics(K, "K")
    return rgb, depth, mask


def detect(rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray, K: np.ndarray,
           cfg: PerceptionConfig = PerceptionConfig()) -> Detection | None:
    """The object's points if the frame holds a usable view of it, else None.

    rgb [H, W, 3] uint8, depth [H, W] metres (0 or NaN = invalid), mask [H, W] bool.
    """
    rgb, depth, mask = check_frame(rgb, depth, mask, K)
    if not mask.any():
        return None
    valid = _erode(mask, cfg.erode_px)
    with np.errstate(invalid="ignore"):
        valid &= np.isfinite(depth) & (depth > cfg.min_depth) & (depth < cfg.max_depth)
    rows, cols = np.nonzero(valid)
    if len(rows) < cfg.min_points:
        return None
    uv = np.stack([cols, rows], 1).astype(np.int32)
    colors = rgb[rows, cols].astype(np.float32) / 255.0
    return Detection(points_cam=backproject(depth, K, uv), colors=colors, uv=uv, mask=mask)


def initial_object_pose(points_world: np.ndarray) -> np.ndarray:
    """T_world_obj chosen at the first detection: origin at the points' centroid, z along the
    world vertical, x along the principal axis of the points' ground-plane projection (its
    sign: towards the side holding more points beyond the centroid, so that it is repeatable)."""
    p = np.asarray(points_world, dtype=np.float64)
    c = p.mean(0)
    xy = p[:, :2] - c[:2]
    w, V = np.linalg.eigh(xy.T @ xy / len(xy))
    a = V[:, np.argmax(w)]
    if np.count_nonzero(xy @ a > 0) < len(xy) / 2:
        a = -a
    T = np.eye(4)
    T[:3, 0] = (a[0], a[1], 0.0)
    T[:3, 1] = (-a[1], a[0], 0.0)
    T[:3, 2] = (0.0, 0.0, 1.0)
    T[:3, 3] = c
    return T
