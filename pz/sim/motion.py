"""The target's four motion patterns, as planar state machines on (x, y, yaw).

Every change of pose is tested first with ``is_free(x, y, yaw)`` (the object's footprint
against the occupancy grid and the agent); a change that would collide is never applied.
So the object can stop for a step but never overlaps anything.

- bb  (Bouncing Ball): travels at ``step_m`` a step along its travel heading, while its
  body turns towards that heading by at most ``turn_deg`` a step; on a collision it draws
  a new random heading (one with ``lookahead_steps`` free steps ahead) and goes on at once.
- fb  (Forward & Backward): travels along its initial front, reverses at a collision,
  and never rotates.
- sg  (Stop & Go): Bouncing Ball for ``go_steps``, then stands exactly still for
  ``stop_steps``, and so on. The defaults (100 / 100) follow the paper's supplementary
  figure, where the object stops once for 100 steps within 300.
- cbb (Curved Bouncing Ball): like bb, but the travel heading turns by ``yaw_rate`` every
  step (an arc) at ``speed`` m a step; both are redrawn at every collision and every
  ``curve_steps`` steps (a new curve).

When the body's turn is blocked (a long object beside a wall) it translates without
turning and catches up later. An
object boxed in (by the agent, say) with no free heading stands still for
``boxed_wait_steps`` steps before it looks again.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from ..config import Angle, ConfigError, Count, NonNegative, Positive, checked

MOTIONS = ("bb", "fb", "sg", "cbb")
MOTION_NAMES = {"bb": "Bouncing Ball", "fb": "Forward & Backward", "sg": "Stop & Go", "cbb": "Curved Bouncing Ball"}

# is_free(x, y, yaw): True if the object is free at every position given (x, y scalars or
# arrays of the same length) with body yaw ``yaw``.
IsFree = Callable[..., bool]


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class MotionConfig:
    """How the target moves."""

    kind: str = "bb"  # one of bb, fb, sg, cbb
    step_m: Positive = 0.05  # translation per step (bb, fb, sg), metres
    turn_deg: Angle = 10.0  # largest rotation per step, degrees
    go_steps: Count = 100  # sg: steps of motion before each stop
    stop_steps: Count = 100  # sg: steps standing still
    speed_range: tuple[Positive, Positive] = (0.03, 0.07)  # cbb: speed drawn per curve, metres per step
    yaw_rate_range_deg: tuple[NonNegative, NonNegative] = (1.5, 5.0)  # cbb: |yaw rate| per curve, deg a step
    curve_steps: Count = 40  # cbb: a new curve after this many steps
    heading_tries: Count = 24  # headings tried after a collision before standing still
    boxed_wait_steps: Count = 5  # boxed in (no heading found): stand still this many steps, then retry
    lookahead_steps: Count = 6  # a new heading must leave this many free steps ahead

    def __post_init__(self):
        if self.kind not in MOTIONS:
            raise ConfigError(f"unknown motion {self.kind!r}; valid: {list(MOTIONS)}")
        if not self.speed_range[0] <= self.speed_range[1]:
            raise ConfigError(f"speed_range must be increasing, got {self.speed_range}")
        if not self.yaw_rate_range_deg[0] <= self.yaw_rate_range_deg[1] <= self.turn_deg:
            raise ConfigError(f"yaw_rate_range_deg must lie in [0, turn_deg], got {self.yaw_rate_range_deg}")


@dataclasses.dataclass(kw_only=True)
class MotionState:
    """Pose on the floor plus the pattern's internal state."""

    x: float
    y: float
    yaw: float  # body yaw of O in the world, radians
    heading: float = 0.0  # direction of travel, radians
    phase_step: int = 0  # sg: steps into the current go/stop phase; cbb: steps into the curve
    stopped: bool = False  # sg: in a stop phase
    speed: float = 0.0  # metres per step
    yaw_rate: float = 0.0  # cbb: heading change per step, radians
    bounces: int = 0
    wait: int = 0  # steps left to stand still after finding no free heading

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
        """The object starts travelling along its front (+x of O)."""
        s = MotionState(x=x, y=y, yaw=yaw, heading=yaw, speed=self.cfg.step_m)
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
        if s.wait:
            s.wait -= 1
            return s
        if k == "cbb":
            s.phase_step += 1
            if s.phase_step > self.cfg.curve_steps:
                self._new_curve(s, rng)
            s.heading = _wrap(s.heading + s.yaw_rate)
        if self._move(s, s.heading, is_free):
            return s
        # collision: a new random heading with free room ahead, taken at once
        s.bounces += 1
        h = self._pick_heading(s, is_free, rng)
        if h is None:
            s.wait = max(self.cfg.boxed_wait_steps - 1, 0)
            return s
        s.heading = h
        if k == "cbb":
            self._new_curve(s, rng)
        self._move(s, h, is_free)  # translates: the heading's first step was checked free
        return s

    # -- pieces

    def _move(self, s: MotionState, heading: float, is_free: IsFree) -> bool:
        """Translate along ``heading`` and turn the body towards it (if that is free too).

        Returns False, changing nothing, when the translation is blocked.
        """
        nx, ny = s.x + s.speed * math.cos(heading), s.y + s.speed * math.sin(heading)
        d = max(-self.turn, min(self.turn, _wrap(heading - s.yaw)))
        yaw = _wrap(s.yaw + d)
        if d != 0.0 and is_free(nx, ny, yaw):
            s.x, s.y, s.yaw = nx, ny, yaw
            return True
        if is_free(nx, ny, s.yaw):
            s.x, s.y = nx, ny
            return True
        return False

    def _step_fb(self, s: MotionState, is_free: IsFree) -> MotionState:
        nx, ny = s.x + s.speed * math.cos(s.heading), s.y + s.speed * math.sin(s.heading)
        if is_free(nx, ny, s.yaw):
            s.x, s.y = nx, ny
        else:
            s.heading = _wrap(s.heading + math.pi)
            s.bounces += 1
        return s

    def _pick_heading(self, s: MotionState, is_free: IsFree, rng) -> float | None:
        """A random heading whose next ``lookahead_steps`` straight steps are free."""
        ahead = s.speed * np.arange(1, self.cfg.lookahead_steps + 1)
        for _ in range(self.cfg.heading_tries):
            h = float(rng.uniform(-math.pi, math.pi))
            c, sn = math.cos(h), math.sin(h)
            # the first step alone first: most rejected headings fail there, cheaply
            if is_free(s.x + ahead[0] * c, s.y + ahead[0] * sn, s.yaw) and \
                    is_free(s.x + ahead[1:] * c, s.y + ahead[1:] * sn, s.yaw):
                return h
        return None

    def _new_curve(self, s: MotionState, rng) -> None:
        lo, hi = self.cfg.speed_range
        s.speed = float(rng.uniform(lo, hi))
        a, b = self.cfg.yaw_rate_range_deg
        s.yaw_rate = math.radians(float(rng.uniform(a, b))) * (1.0 if rng.random() < 0.5 else -1.0)
        s.phase_step = 0
