"""The target's four motion patterns, as planar state machines on (x, y, yaw).

Every change of pose is tested first with ``is_free(x, y, yaw)`` (the object's footprint
against the occupancy grid and the agent); a change that would collide is never applied.
So the object can stop for a step but never overlaps anything.

- bb  (Bouncing Ball): travels along its front (+x of O) at ``step_m``; on a collision it
  draws a new random heading and turns in place towards it, at most ``turn_deg`` a step.
- fb  (Forward & Backward): travels along its initial front, reverses at a collision,
  and never rotates.
- sg  (Stop & Go): Bouncing Ball for ``go_steps``, then stands exactly still for
  ``stop_steps``, and so on. The defaults (100 / 100) follow the paper's supplementary
  figure, where the object stops once for 100 steps within 300.
- cbb (Curved Bouncing Ball): travels along arcs, turning ``yaw_rate`` a step at
  ``speed`` m a step; both are redrawn at every collision (after the in-place turn to a
  new random heading) and every ``curve_steps`` steps (a new curve).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable

import numpy as np

from ..config import ConfigError

MOTIONS = ("bb", "fb", "sg", "cbb")
MOTION_NAMES = {"bb": "Bouncing Ball", "fb": "Forward & Backward", "sg": "Stop & Go", "cbb": "Curved Bouncing Ball"}

IsFree = Callable[[float, float, float], bool]


@dataclasses.dataclass(frozen=True)
class MotionConfig:
    """How the target moves."""

    kind: str = "bb"  # one of bb, fb, sg, cbb
    step_m: float = 0.05  # translation per step (bb, fb, sg), metres
    turn_deg: float = 10.0  # largest rotation per step, degrees
    go_steps: int = 100  # sg: steps of motion before each stop
    stop_steps: int = 100  # sg: steps standing still
    speed_range: tuple = (0.03, 0.07)  # cbb: speed drawn per curve, metres per step
    yaw_rate_range_deg: tuple = (1.5, 5.0)  # cbb: |yaw rate| drawn per curve, degrees per step
    curve_steps: int = 40  # cbb: a new curve after this many steps
    heading_tries: int = 24  # headings tried after a collision before standing still this step
    lookahead_steps: int = 6  # a new heading must leave this many free steps ahead

    def __post_init__(self):
        if self.kind not in MOTIONS:
            raise ConfigError(f"unknown motion {self.kind!r}; valid: {list(MOTIONS)}")
        if not (0 < self.speed_range[0] <= self.speed_range[1]):
            raise ConfigError(f"speed_range must be increasing and positive, got {self.speed_range}")
        if not (0 <= self.yaw_rate_range_deg[0] <= self.yaw_rate_range_deg[1] <= self.turn_deg):
            raise ConfigError(f"yaw_rate_range_deg must lie in [0, turn_deg], got {self.yaw_rate_range_deg}")


@dataclasses.dataclass
class MotionState:
    """Pose on the floor plus the pattern's internal state."""

    x: float
    y: float
    yaw: float  # body yaw of O in the world, radians
    travel: float = 0.0  # fb: +1 forward along the initial front, -1 backwards
    target_yaw: float | None = None  # set while turning in place
    phase_step: int = 0  # sg: steps into the current go/stop phase; cbb: steps into the curve
    stopped: bool = False  # sg: in a stop phase
    speed: float = 0.0  # cbb
    yaw_rate: float = 0.0  # cbb, radians per step
    bounces: int = 0

    def pose(self) -> tuple[float, float, float]:
        return self.x, self.y, self.yaw


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class ObjectMotion:
    """Advances a MotionState by one step of the configured pattern."""

    def __init__(self, cfg: MotionConfig):
        self.cfg = cfg
        self.turn = math.radians(cfg.turn_deg)

    def start(self, x: float, y: float, yaw: float, rng: np.random.Generator) -> MotionState:
        s = MotionState(x, y, yaw, travel=1.0)
        if self.cfg.kind == "cbb":
            self._new_curve(s, rng)
        return s

    def step(self, s: MotionState, is_free: IsFree, rng: np.random.Generator) -> MotionState:
        k = self.cfg.kind
        if k == "fb":
            return self._step_fb(s, is_free)
        if k == "sg":
            s.phase_step += 1
            limit = self.cfg.stop_steps if s.stopped else self.cfg.go_steps
            if s.phase_step > limit:
                s.stopped, s.phase_step = not s.stopped, 1
            if s.stopped:
                return s
        if s.target_yaw is not None:
            return self._turn_in_place(s, is_free, rng)
        if k == "cbb":
            return self._step_cbb(s, is_free, rng)
        return self._advance(s, self.cfg.step_m, 0.0, is_free, rng)

    # -- patterns

    def _step_fb(self, s: MotionState, is_free: IsFree) -> MotionState:
        d = self.cfg.step_m * s.travel
        nx, ny = s.x + d * math.cos(s.yaw), s.y + d * math.sin(s.yaw)
        if is_free(nx, ny, s.yaw):
            s.x, s.y = nx, ny
        else:
            s.travel = -s.travel
            s.bounces += 1
        return s

    def _step_cbb(self, s: MotionState, is_free: IsFree, rng) -> MotionState:
        s.phase_step += 1
        if s.phase_step > self.cfg.curve_steps:
            self._new_curve(s, rng)
        return self._advance(s, s.speed, s.yaw_rate, is_free, rng)

    def _advance(self, s: MotionState, dist: float, dyaw: float, is_free: IsFree, rng) -> MotionState:
        yaw = _wrap(s.yaw + dyaw)
        nx, ny = s.x + dist * math.cos(yaw), s.y + dist * math.sin(yaw)
        if is_free(nx, ny, yaw):
            s.x, s.y, s.yaw = nx, ny, yaw
            return s
        s.bounces += 1
        s.target_yaw = self._pick_heading(s, is_free, rng)
        if s.target_yaw is None:
            return s  # boxed in: stand still this step, try again next step
        return self._turn_in_place(s, is_free, rng)

    def _turn_in_place(self, s: MotionState, is_free: IsFree, rng) -> MotionState:
        err = _wrap(s.target_yaw - s.yaw)
        d = max(-self.turn, min(self.turn, err))
        yaw = _wrap(s.yaw + d)
        if not is_free(s.x, s.y, yaw):  # the turn itself is blocked: choose again next step
            s.target_yaw = None
            return s
        s.yaw = yaw
        if abs(err) <= self.turn + 1e-12:
            s.yaw = _wrap(s.target_yaw)
            s.target_yaw = None
            if self.cfg.kind == "cbb":
                self._new_curve(s, rng)
        return s

    def _pick_heading(self, s: MotionState, is_free: IsFree, rng) -> float | None:
        """A random heading whose next ``lookahead_steps`` straight steps are free."""
        step = self.cfg.step_m if self.cfg.kind != "cbb" else max(self.cfg.speed_range)
        for _ in range(self.cfg.heading_tries):
            h = float(rng.uniform(-math.pi, math.pi))
            c, sn = math.cos(h), math.sin(h)
            if all(is_free(s.x + i * step * c, s.y + i * step * sn, h) for i in range(1, self.cfg.lookahead_steps + 1)):
                return h
        return None

    def _new_curve(self, s: MotionState, rng) -> None:
        lo, hi = self.cfg.speed_range
        s.speed = float(rng.uniform(lo, hi))
        a, b = self.cfg.yaw_rate_range_deg
        s.yaw_rate = math.radians(float(rng.uniform(a, b))) * (1.0 if rng.random() < 0.5 else -1.0)
        s.phase_step = 0
