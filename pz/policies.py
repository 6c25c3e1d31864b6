"""Policies: what the agent senses and knows in, one discrete action out.

Every policy sees the same things: the step's Observation (RGB-D, mask, its own camera pose),
the mapper's step (was the object detected, registered), the estimator's current state of
the object (None before the first detection), and, from ``reset``, the scene's floor
occupancy map and its own body and camera. Ground truth never reaches a policy.

Built here:
- ``to``, Tracking-Only: Tracking Mode forever. It turns (10 deg a step) to bring the mask's
  centroid to the image centre, and steps forward while the object is farther than 2.5 m,
  or farther than 1.5 m and less than half the image tall. When the object is out of sight
  it turns towards the estimator's prediction, and before any detection it turns in place.
- ``rw``, Random Walk: forward, left or right at random, never forward into the map's
  obstacles or again after a refused step, blind to the object's motion.

Both map the object whenever it is visible: the episode runner feeds every frame to the
same mapper and estimator whatever the policy.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .config import ConfigError
from .sim import Action, AgentConfig, CameraConfig, Observation
from .sim.agent import apply_action
from .sim.occupancy import OccupancyGrid


@dataclasses.dataclass(frozen=True)
class PolicyInput:
    """What a policy may read at one step."""

    obs: Observation
    detected: bool  # the mapper found the object in this frame
    registered: bool  # ... and registered it (a pose measurement)
    estimate: object | None  # graphs.ObjectState after this step (None before the first detection)


@dataclasses.dataclass(frozen=True)
class PolicyContext:
    """What a policy knows for the whole episode."""

    occupancy: OccupancyGrid  # the scene's static floor map
    agent: AgentConfig
    camera: CameraConfig
    rng: np.random.Generator  # the policy's own stream of the episode's seed


class Policy:
    """Base of all policies: ``reset`` once per episode, then ``act`` once per step."""

    name = "policy"

    def reset(self, ctx: PolicyContext) -> None:
        self.ctx = ctx

    def act(self, inp: PolicyInput) -> Action:
        raise NotImplementedError

    @property
    def mode(self) -> str:
        """The mode the last action was chosen in (for the episode's record)."""
        return self.name

    def forward_free(self, obs: Observation) -> bool:
        """A forward step from here stays clear of the map's obstacles."""
        nxt = apply_action(obs.agent, Action.FORWARD, self.ctx.agent)
        return not self.ctx.occupancy.disc_collides((nxt.x, nxt.y), self.ctx.agent.radius)


@dataclasses.dataclass(frozen=True)
class TrackingConfig:
    """Tracking Mode's targets (the paper's)."""

    centre_tol_deg: float = 5.0  # turn when the mask centroid is farther off-axis than this (half a turn)
    near_m: float = 1.5  # never step closer than this
    far_m: float = 2.5  # always step closer when farther than this
    fill: float = 0.5  # between near and far, step closer while the mask is less tall than this share of the image

    def __post_init__(self):
        if not 0 < self.near_m < self.far_m:
            raise ConfigError(f"tracking: need 0 < near_m < far_m, got {self.near_m}, {self.far_m}")
        if not 0 < self.fill <= 1 or self.centre_tol_deg <= 0:
            raise ConfigError(f"tracking: need fill in (0, 1] and centre_tol_deg > 0, got {self.fill}, "
                              f"{self.centre_tol_deg}")


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def _turn_towards(bearing: float, tol: float) -> Action | None:
    if abs(bearing) <= tol:
        return None
    return Action.TURN_LEFT if bearing > 0 else Action.TURN_RIGHT


class TrackingOnly(Policy):
    """Keeps the object centred and at tracking distance, and nothing else."""

    name = "to"

    def __init__(self, cfg: TrackingConfig = TrackingConfig()):
        self.cfg = cfg

    @property
    def mode(self) -> str:
        return "tracking"

    def act(self, inp: PolicyInput) -> Action:
        obs, c = inp.obs, self.cfg
        tol = math.radians(c.centre_tol_deg)
        mask = obs.mask
        if inp.detected and mask.any():
            rows, cols = np.nonzero(mask)
            u = float(cols.mean())
            bearing = -math.atan2(u - obs.K[0, 2], obs.K[0, 0])  # left of the image centre: positive (turn left)
            turn = _turn_towards(bearing, tol)
            if turn is not None:
                return turn
            z = obs.depth[rows, cols]
            z = z[np.isfinite(z) & (z > 0)]
            dist = self._distance(obs, float(np.median(z)) if len(z) else math.inf, u, float(rows.mean()))
            tall = (rows.max() - rows.min() + 1) / mask.shape[0]
            closer = dist > c.far_m or (dist > c.near_m and tall < c.fill)
            return Action.FORWARD if closer and self.forward_free(obs) else Action.STAY
        if inp.estimate is not None:  # out of sight: towards where the object should be
            p = inp.estimate.T_world_obj[:3, 3]
            a = obs.agent
            bearing = _wrap(math.atan2(p[1] - a.y, p[0] - a.x) - a.yaw)
            turn = _turn_towards(bearing, tol)
            if turn is not None:
                return turn
            dist = math.hypot(p[0] - a.x, p[1] - a.y)
            return Action.FORWARD if dist > c.far_m and self.forward_free(obs) else Action.STAY
        return Action.TURN_LEFT  # never seen: look around

    @staticmethod
    def _distance(obs: Observation, z: float, u: float, v: float) -> float:
        """Floor distance from the agent to the masked point at pixel (u, v) and depth z."""
        if not math.isfinite(z):
            return math.inf
        ray = np.array([(u - obs.K[0, 2]) / obs.K[0, 0], (v - obs.K[1, 2]) / obs.K[1, 1], 1.0]) * z
        p = obs.T_world_cam[:3, :3] @ ray + obs.T_world_cam[:3, 3]
        return math.hypot(p[0] - obs.agent.x, p[1] - obs.agent.y)


@dataclasses.dataclass(frozen=True)
class RandomWalkConfig:
    """The random walk's odds."""

    p_forward: float = 1.0 / 3.0  # chance of a forward step (where free); turns share the rest equally

    def __post_init__(self):
        if not 0 <= self.p_forward <= 1:
            raise ConfigError(f"random walk: p_forward must lie in [0, 1], got {self.p_forward}")


class RandomWalk(Policy):
    """Random actions that avoid known obstacles; ignores the object."""

    name = "rw"

    def __init__(self, cfg: RandomWalkConfig = RandomWalkConfig()):
        self.cfg = cfg

    @property
    def mode(self) -> str:
        return "random"

    def act(self, inp: PolicyInput) -> Action:
        rng = self.ctx.rng
        turn = Action.TURN_LEFT if rng.random() < 0.5 else Action.TURN_RIGHT
        if rng.random() < self.cfg.p_forward and not inp.obs.collided and self.forward_free(inp.obs):
            return Action.FORWARD
        return turn


POLICIES = {"rw": RandomWalk, "to": TrackingOnly}


def make_policy(name: str) -> Policy:
    """A fresh policy by name; an unknown name is a ConfigError that lists the built ones."""
    if name not in POLICIES:
        raise ConfigError(f"unknown policy {name!r}; built: {sorted(POLICIES)}")
    return POLICIES[name]()
