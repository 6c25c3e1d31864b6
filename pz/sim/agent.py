"""The agent: a disc on the floor with discrete actions and a fixed front-facing camera.

Camera frame C follows OpenCV: x right, y down, z forward (the optical axis). The camera
sits ``height_m`` above the floor at the agent's centre, pitched down by ``tilt_deg``, so
an object 1 to 2.5 m ahead is in view: with the defaults (1.2 m, 25 deg, 90 deg FOV) the
image spans 20 deg above to 70 deg below the horizon, and the floor is visible from
0.44 m ahead of the agent.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Annotated

import numpy as np

from ..config import Angle, Domain, Positive, checked


class Action(enum.IntEnum):
    """Habitat's discrete actions, plus standing still."""

    STAY = 0
    FORWARD = 1
    TURN_LEFT = 2  # counter-clockwise seen from above
    TURN_RIGHT = 3


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class AgentConfig:
    """Body and action sizes."""

    radius: Positive = 0.18  # body radius, metres
    forward_m: Positive = 0.15  # length of a forward step, metres
    turn_deg: Angle = 10.0  # size of a turn, degrees


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class CameraConfig:
    """The RGB-D sensor."""

    width: Annotated[int, Domain(2, 4096)] = 512  # pixels
    height: Annotated[int, Domain(2, 4096)] = 512  # pixels
    hfov_deg: Annotated[float, Domain(1.0, 179.0, low_open=True, high_open=True)] = 90.0  # horizontal FOV, deg
    height_m: Positive = 1.2  # optical centre above the floor, metres
    tilt_deg: Annotated[float, Domain(-90.0, 90.0, low_open=True, high_open=True)] = 25.0  # downward pitch of the
    # optical axis, degrees
    near: Positive = 0.05  # closer depth is invalid (0), metres
    far: Positive = 10.0  # farther depth is invalid (0), metres

    def __post_init__(self):
        if not self.near < self.far:
            raise ValueError(f"need near < far (metres), got near = {self.near}, far = {self.far}: "
                             f"no depth would be valid")

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsics, square pixels, principal point at the image centre.

        Pixel (u, v) has its centre at integer coordinates (OpenCV convention).
        """
        f = 0.5 * self.width / math.tan(math.radians(self.hfov_deg) / 2)
        return np.array([[f, 0.0, (self.width - 1) / 2], [0.0, f, (self.height - 1) / 2], [0.0, 0.0, 1.0]])


@dataclasses.dataclass(frozen=True, kw_only=True)
class AgentPose:
    """Planar pose of the agent's centre."""

    x: float
    y: float
    yaw: float  # radians, counter-clockwise from world +x

    @property
    def xy(self) -> np.ndarray:
        return np.array([self.x, self.y])


def camera_pose(pose: AgentPose, cam: CameraConfig) -> np.ndarray:
    """T_world_cam for the agent at ``pose``."""
    cy, sy = math.cos(pose.yaw), math.sin(pose.yaw)
    ct, st = math.cos(math.radians(cam.tilt_deg)), math.sin(math.radians(cam.tilt_deg))
    z = np.array([cy * ct, sy * ct, -st])  # optical axis
    x = np.array([sy, -cy, 0.0])  # image right
    y = np.cross(z, x)  # image down
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = (pose.x, pose.y, cam.height_m)
    return T


def apply_action(pose: AgentPose, action: Action, cfg: AgentConfig) -> AgentPose:
    """The pose an action would lead to, before any collision test."""
    if action == Action.FORWARD:
        return AgentPose(
            x=pose.x + cfg.forward_m * math.cos(pose.yaw), y=pose.y + cfg.forward_m * math.sin(pose.yaw), yaw=pose.yaw
        )
    if action in (Action.TURN_LEFT, Action.TURN_RIGHT):
        d = math.radians(cfg.turn_deg) * (1.0 if action == Action.TURN_LEFT else -1.0)
        return AgentPose(x=pose.x, y=pose.y, yaw=(pose.yaw + d + math.pi) % (2 * math.pi) - math.pi)
    if action == Action.STAY:
        return pose
    raise ValueError(f"unknown action {action!r}; valid: {[a.name for a in Action]}")
