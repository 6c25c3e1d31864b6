"""Scripted agents that use ground truth, for measuring the pipeline apart from any policy.

``follow``: keeps the object in view at about 1.5-2 m (turns towards the true object,
steps forward when it is far). ``orbit``: circles a standing object so that every side
is seen. Both are harnesses for benchmarks and tests, never policies.
"""

from __future__ import annotations

import math

from pz.sim import Action, World


def _bearing(world: World, x: float, y: float) -> tuple[float, float]:
    a = world.agent
    d = math.hypot(x - a.x, y - a.y)
    b = math.atan2(y - a.y, x - a.x) - a.yaw
    return d, (b + math.pi) % (2 * math.pi) - math.pi


def follow_action(world: World, far: float = 2.0, turn_tol_deg: float = 8.0) -> Action:
    """Turn towards the true object; step forward when it is farther than ``far``."""
    d, b = _bearing(world, world.obj.x, world.obj.y)
    if abs(b) > math.radians(turn_tol_deg):
        return Action.TURN_LEFT if b > 0 else Action.TURN_RIGHT
    if d > far:
        return Action.FORWARD
    return Action.STAY


class Orbit:
    """Circles a standing object: goes to waypoints on a circle of ``radius`` around its true
    centre, ``step_deg`` apart, and at each one turns to face the object and looks once.
    Waypoints the agent cannot stand on are skipped; ``done`` after one full turn."""

    def __init__(self, world: World, radius: float = 1.5, step_deg: float = 20.0, arrive: float = 0.15):
        self.radius, self.step, self.arrive = radius, math.radians(step_deg), arrive
        a = world.agent
        self.theta0 = math.atan2(a.y - world.obj.y, a.x - world.obj.x)
        self.k = 0
        self.n = int(math.ceil(2 * math.pi / self.step)) + 1
        self.turns = 0

    @property
    def done(self) -> bool:
        return self.k >= self.n

    def all_free(self, world: World, clearance: float = 0.15) -> bool:
        """Every waypoint, and a margin around it, is free for the agent."""
        for k in range(self.n):
            t = self.theta0 + k * self.step
            for r in (self.radius - clearance, self.radius, self.radius + clearance):
                if world.agent_collides(world.obj.x + r * math.cos(t), world.obj.y + r * math.sin(t)):
                    return False
        return True

    def _waypoint(self, world: World):
        while self.k < self.n:
            t = self.theta0 + self.k * self.step
            x, y = world.obj.x + self.radius * math.cos(t), world.obj.y + self.radius * math.sin(t)
            if not world.agent_collides(x, y):
                return x, y
            self.k += 1
        return None

    def action(self, world: World, collided: bool = False) -> Action:
        wp = self._waypoint(world)
        if wp is None:
            return Action.STAY
        d, b = _bearing(world, *wp)
        if collided or self.turns > 80:  # blocked on the way: give this waypoint up
            self.k += 1
            self.turns = 0
            return Action.STAY
        if d > self.arrive:
            self.turns += 1
            if abs(b) > math.radians(8.0):
                return Action.TURN_LEFT if b > 0 else Action.TURN_RIGHT
            return Action.FORWARD
        _, bo = _bearing(world, world.obj.x, world.obj.y)
        if abs(bo) > math.radians(6.0):
            return Action.TURN_LEFT if bo > 0 else Action.TURN_RIGHT
        self.k += 1  # facing the object at the waypoint: this step's frame is the look
        self.turns = 0
        return Action.STAY
