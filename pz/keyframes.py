"""Keyframes: the registered frames that the object model keeps, with their object points.

A keyframe is one sensed frame expressed in the object frame O (the frame fixed to the
object at its first detection): the camera's pose in O, the image, depth and mask it saw,
and its valid masked pixels back-projected into O. The Gaussian model optimises against
keyframes, and the COLMAP export writes them out.
"""

from __future__ import annotations

import dataclasses

import numpy as np


@dataclasses.dataclass(kw_only=True)
class Keyframe:
    """One registered frame, in the object frame O."""

    step: int  # the episode step it was sensed at
    T_obj_cam: np.ndarray  # [4, 4] float64, the camera in O (registration's result)
    K: np.ndarray  # [3, 3] float64 intrinsics, pixel centres at integer coordinates
    rgb: np.ndarray  # [H, W, 3] uint8
    depth: np.ndarray  # [H, W] float32 z-depth, metres, 0 = invalid
    mask: np.ndarray  # [H, W] bool, the object's pixels
    uv: np.ndarray  # [M, 2] int32 (column, row) of the valid masked pixels
    points_obj: np.ndarray  # [M, 3] float64 those pixels back-projected into O, metres
    colors: np.ndarray  # [M, 3] float32 their colours in [0, 1]

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])


class KeyframeStore:
    """The keyframes kept so far, at most ``capacity``; when full, every other one of the
    oldest half is dropped so that the store keeps spanning the whole capture."""

    def __init__(self, capacity: int = 100):
        if capacity < 2:
            raise ValueError(f"keyframe capacity must be at least 2, got {capacity}")
        self.capacity = int(capacity)
        self.frames: list[Keyframe] = []

    def add(self, kf: Keyframe) -> None:
        self.frames.append(kf)
        if len(self.frames) > self.capacity:
            half = len(self.frames) // 2
            self.frames = self.frames[:half][::2] + self.frames[half:]

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self):
        return iter(self.frames)

    def __getitem__(self, i: int) -> Keyframe:
        return self.frames[i]
