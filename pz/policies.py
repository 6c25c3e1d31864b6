"""Policies: what the agent senses and knows in, one discrete action out.

Every policy sees the same things: the step's Observation (RGB-D, mask, its own camera pose),
the mapper's step (was the object detected, registered), the estimator's current state of
the object (None before the first detection), and, from ``reset``, the scene's floor
occupancy map and its own body and camera. Ground truth never reaches a policy.

Built here:
- ``to``, Tracking-Only: Tracking Mode forever. It turns (10 deg a step) to bring the mask's
  centroid to the image centre, and steps forward while the object is farther than 2.5 m,
  or farther than 1.5 m and less than half the image tall. When the object is out of sight
  it turns towards the estimator's prediction (a full circle in place once it has faced the
  predicted place for a few steps without seeing the object), and before any detection it
  turns in place.
- ``rw``, Random Walk: forward, left or right at random, never forward into the map's
  obstacles or again after a refused step, blind to the object's motion.
- ``paparazzo`` and ``ris``: Tracking Mode until the gate is confident, then Mapping Mode
  (``ActiveMapping``): the view of least B (Paparazzo) or a random feasible one (RIS), reached
  along an OMPL path without turning the object out of view (``pz.planning``).

All map the object whenever it is visible: the episode runner feeds every frame to the
same mapper and estimator whatever the policy.
"""

from __future__ import annotations

import dataclasses
import math
import time
from typing import Annotated

import numpy as np

from .config import ConfigError, Domain, NonNegativeInt, Positive, PositiveShare, Share, checked
from .planning import PlannerConfig, PlanningMap, agent_steps, plan_path, planar, propagate, ring_viewpoints, sync_cost
from .sim import Action, AgentConfig, AgentPose, CameraConfig, Observation, camera_pose
from .sim.agent import apply_action
from .sim.occupancy import OccupancyGrid


@dataclasses.dataclass(frozen=True, kw_only=True)
class PolicyInput:
    """What a policy may read at one step."""

    obs: Observation
    detected: bool  # the mapper found the object in this frame
    registered: bool  # ... and registered it (a pose measurement)
    estimate: object | None  # graphs.ObjectState after this step (None before the first detection)
    mapping: bool = False  # the gate's verdict after this step: confident enough for Mapping Mode
    forecast: object = None  # n -> graphs.Forecast of the next n object poses (None before the first detection)
    model: object = None  # the Gaussian model G_O with its H_train (None where it is off)
    object_radius: float = 0.0  # the object's footprint radius, from P, metres


@dataclasses.dataclass(frozen=True, kw_only=True)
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


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class TrackingConfig:
    """Tracking Mode's targets (the paper's)."""

    centre_tol_deg: Annotated[float, Domain(0.0, 90.0, low_open=True)] = 5.0  # turn when the mask centroid is farther
    # off-axis than this (half a turn)
    near_m: Positive = 1.5  # never step closer than this
    far_m: Positive = 2.5  # always step closer when farther than this
    fill: PositiveShare = 0.5  # between near and far, step closer while the mask is less tall than this share of it
    search_after: NonNegativeInt = 3  # out of sight: after this many steps facing the predicted place without seeing
    # the object there, the prediction is wrong: turn a full circle in place to find it (0: never)

    def __post_init__(self):
        if not self.near_m < self.far_m:
            raise ConfigError(f"tracking: need near_m < far_m, got {self.near_m}, {self.far_m}")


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

    def reset(self, ctx: PolicyContext) -> None:
        super().reset(ctx)
        self.found(True)

    def found(self, left: bool | None = None) -> None:
        """The object is in sight (``left``: left of the image centre): no search is due."""
        self._missed = 0  # steps facing the predicted place without seeing the object
        self._scan = 0  # turns left of a search circle
        if left is not None:
            self._scan_turn = Action.TURN_LEFT if left else Action.TURN_RIGHT

    def act(self, inp: PolicyInput) -> Action:
        obs, c = inp.obs, self.cfg
        tol = math.radians(c.centre_tol_deg)
        mask = obs.mask
        if inp.detected and mask.any():
            bearing, dist, tall = self.sighting(obs)
            self.found(bearing > 0)
            turn = _turn_towards(bearing, tol)
            if turn is not None:
                return turn
            closer = dist > c.far_m or (dist > c.near_m and tall < c.fill)
            return Action.FORWARD if closer and self.forward_free(obs) else Action.STAY
        if inp.estimate is not None:  # out of sight: towards where the object should be
            if self._scan > 0:  # searching: the prediction was looked at and the object was not there
                self._scan -= 1
                return self._scan_turn
            p = inp.estimate.T_world_obj[:3, 3]
            a = obs.agent
            bearing = _wrap(math.atan2(p[1] - a.y, p[0] - a.x) - a.yaw)
            if c.search_after and abs(bearing) < math.radians(0.5 * self.ctx.camera.hfov_deg):
                self._missed += 1
                if self._missed >= c.search_after:
                    self._missed = 0
                    self._scan = int(math.ceil(360.0 / self.ctx.agent.turn_deg)) - 1
                    return self._scan_turn
            turn = _turn_towards(bearing, tol)
            if turn is not None:
                return turn
            dist = math.hypot(p[0] - a.x, p[1] - a.y)
            return Action.FORWARD if dist > c.far_m and self.forward_free(obs) else Action.STAY
        return Action.TURN_LEFT  # never seen: look around

    def sighting(self, obs: Observation) -> tuple[float, float, float]:
        """Where the object's mask (not empty) is: the bearing of its centroid off the camera
        axis (radians, left positive), its floor distance from the agent (metres, inf without
        depth) and its height as a share of the image's."""
        rows, cols = np.nonzero(obs.mask)
        u = float(cols.mean())
        bearing = -math.atan2(u - obs.K[0, 2], obs.K[0, 0])
        z = obs.depth[rows, cols]
        z = z[np.isfinite(z) & (z > 0)]
        dist = self._distance(obs, float(np.median(z)) if len(z) else math.inf, u, float(rows.mean()))
        return bearing, dist, (rows.max() - rows.min() + 1) / obs.mask.shape[0]

    @staticmethod
    def _distance(obs: Observation, z: float, u: float, v: float) -> float:
        """Floor distance from the agent to the masked point at pixel (u, v) and depth z."""
        if not math.isfinite(z):
            return math.inf
        ray = np.array([(u - obs.K[0, 2]) / obs.K[0, 0], (v - obs.K[1, 2]) / obs.K[1, 1], 1.0]) * z
        p = obs.T_world_cam[:3, :3] @ ray + obs.T_world_cam[:3, 3]
        return math.hypot(p[0] - obs.agent.x, p[1] - obs.agent.y)


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class RandomWalkConfig:
    """The random walk's odds."""

    p_forward: Share = 1.0 / 3.0  # chance of a forward step (where free); turns share the rest equally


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


class ActiveMapping(Policy):
    """Tracking Mode while the gate is not confident; in Mapping Mode, go to a candidate view
    (``choose``) at the moment the object is predicted there, along an OMPL path, replanning
    when the view is reached, when the prediction moves it, or when the way is blocked, and
    with ``execution = "keep_in_view"`` never turning the object out of view on the way (the paper
    follows the path blind: ``execution = "blind"``). With no feasible
    view or path it falls back to Tracking Mode's action for that step."""

    name = "active"

    def __init__(self, tracking: TrackingConfig = TrackingConfig(), planner=None):
        self.tracker = TrackingOnly(tracking)
        self.cfg = planner or PlannerConfig()

    def reset(self, ctx: PolicyContext) -> None:
        super().reset(ctx)
        self.tracker.reset(ctx)
        self.views = ring_viewpoints(self.cfg)
        self.static_map = PlanningMap(ctx.occupancy, ctx.agent, self.cfg.margin)
        self.plan = None
        self._mode = "tracking"
        self.plans = 0  # plans made (for the episode's record)
        self.fallbacks = 0  # Mapping Mode steps with no feasible view or path
        self.plan_ms: list[dict] = []  # per plan: ms of its parts (map, field, eig, score, ompl)
        self.chosen: list[tuple] = []  # per plan with a path: (step, x, y, yaw) of the chosen view
        self.last_plan: PlanRecord | None = None  # the latest plan's candidates and choice (for recordings)
        self._scores: dict = {}  # what ``choose`` scored the candidates by, for the plan's record

    @property
    def mode(self) -> str:
        return self._mode

    def act(self, inp: PolicyInput) -> Action:
        if inp.detected:
            self.tracker.found()
        if not inp.mapping or inp.estimate is None or inp.forecast is None:
            self.plan, self._mode = None, "tracking"
            return self.tracker.act(inp)
        self._mode = "mapping"
        if self._stale(inp):
            self.plan = self._make_plan(inp)
        if self.plan is None:
            self.fallbacks += 1
            return self.tracker.act(inp)
        return self._follow(inp)

    # -- choosing

    def choose(self, inp: PolicyInput, steps: np.ndarray, feasible: np.ndarray, ms: dict) -> list:
        """Candidate (i, x) pairs, best first, among the feasible ones of steps [N_h, V]
        (``ms["eig"]``: the milliseconds spent on EIG, where it is computed)."""
        raise NotImplementedError

    def _make_plan(self, inp: PolicyInput):
        c = self.cfg
        obs = inp.obs
        ms = {"eig": 0.0}
        t0 = time.perf_counter()
        fc = inp.forecast(c.horizon)
        o = planar(fc.T_world_obj)  # [N_h, 3]
        m = self._map(obs, o, inp.object_radius)
        cands = propagate(self.views, o)  # [N_h, V, 3]
        clear = inp.object_radius + self.ctx.agent.radius + c.margin
        apart = np.hypot(cands[..., 0] - o[:, None, 0], cands[..., 1] - o[:, None, 1]) > clear
        feasible = m.free(cands[..., :2].reshape(-1, 2)).reshape(apart.shape) & apart
        t1 = time.perf_counter()
        field = m.distance_field((obs.agent.x, obs.agent.y))
        t2 = time.perf_counter()
        steps = agent_steps(field, self.ctx.occupancy, (obs.agent.x, obs.agent.y, obs.agent.yaw), cands,
                            self.ctx.agent)
        feasible &= np.isfinite(steps)
        self.plans += 1
        self._scores = {}
        ranked = self.choose(inp, steps, feasible, ms)
        t3 = time.perf_counter()
        plan = None
        for i, x in ranked[:5]:
            goal = cands[i, x]
            path = plan_path(m, (obs.agent.x, obs.agent.y), goal[:2], int(self.ctx.rng.integers(2**31 - 1)),
                             c.ompl_iterations)
            if path is not None:
                plan = _Plan(view=x, due=obs.step + i + 1, goal=goal, waypoints=list(path[1:]), done=False)
                self.chosen.append((obs.step, *map(float, goal)))
                break
        self.last_plan = PlanRecord(step=obs.step, candidates=cands, feasible=feasible, scores=self._scores,
                                    chosen=None if plan is None else (plan.due - obs.step - 1, plan.view),
                                    path=None if plan is None else np.array([(obs.agent.x, obs.agent.y),
                                                                             *plan.waypoints]))
        t4 = time.perf_counter()
        ms.update(map=1e3 * (t1 - t0), field=1e3 * (t2 - t1), ompl=1e3 * (t4 - t3))
        ms["score"] = 1e3 * (t3 - t2) - ms["eig"]
        ms["total"] = 1e3 * (t4 - t0)
        self.plan_ms.append(ms)
        return plan

    def _map(self, obs: Observation, o: np.ndarray, radius: float):
        """The static map with the object's footprint blocked where it is predicted over the next
        steps (the first ten of the horizon: farther ones are too uncertain to wall off)."""
        m = self.static_map.copy()
        m.block_discs(o[:10, :2], radius + self.ctx.agent.radius)
        return m

    # -- following

    def _stale(self, inp: PolicyInput) -> bool:
        p = self.plan
        if p is None or p.done or inp.obs.collided:
            return True
        left = p.due - inp.obs.step
        if left < -self.cfg.horizon // 4:  # long overdue: the view is history
            return True
        if left >= 1:
            o = planar(inp.forecast(left).T_world_obj[-1])
            goal = propagate(self.views[p.view][None], o)[0, 0]
            if np.hypot(*(goal[:2] - p.goal[:2])) > self.cfg.replan_shift:
                return True
        return False

    def _follow(self, inp: PolicyInput) -> Action:
        p, obs, c = self.plan, inp.obs, self.cfg
        a = obs.agent
        p.unseen = 0 if inp.detected else p.unseen + 1
        if c.look_after and p.unseen >= c.look_after:
            return self.tracker.act(inp)  # glance back so the estimator keeps its measurements
        while p.waypoints and math.hypot(p.waypoints[0][0] - a.x, p.waypoints[0][1] - a.y) < c.arrive:
            p.waypoints.pop(0)
        if not p.waypoints:  # at the view: look at the object, then choose the next view
            p.done = True
            return self.tracker.act(inp)
        wx, wy = p.waypoints[0]
        bearing = _wrap(math.atan2(wy - a.y, wx - a.x) - a.yaw)
        want = _turn_towards(bearing, math.radians(c.turn_tol_deg)) or Action.FORWARD
        if want == Action.FORWARD and not self.forward_free(obs):
            p.done = True
            return self.tracker.act(inp)
        if c.execution == "keep_in_view":
            seen = self.tracker.sighting(obs) if inp.detected and obs.mask.any() else None
            if not self._keeps_in_view(seen, want):
                # the path would turn the camera off the object: go on along the edge of the view
                # while that is free and not too close, else Tracking Mode's action
                if (want != Action.FORWARD and self._keeps_in_view(seen, Action.FORWARD) and self.forward_free(obs)
                        and seen[1] > self.tracker.cfg.near_m):
                    return Action.FORWARD
                return self.tracker.act(inp)
        return want

    def _keeps_in_view(self, seen: tuple | None, action: Action) -> bool:
        """After ``action`` the object's centroid, ``seen`` now as TrackingOnly.sighting gives it,
        is at most keep_in_view_deg off the camera axis (False when it is not in sight now)."""
        if seen is None:
            return False
        bearing = math.degrees(seen[0])
        bearing += {Action.TURN_LEFT: -1, Action.TURN_RIGHT: 1}.get(action, 0) * self.ctx.agent.turn_deg
        return abs(bearing) <= self.cfg.keep_in_view_deg


@dataclasses.dataclass(frozen=True, kw_only=True)
class PlanRecord:
    """One Mapping Mode plan as it was made: what a recording shows of it."""

    step: int
    candidates: np.ndarray  # [N_h, V, 3] (x, y, yaw) of the candidate views over the horizon
    feasible: np.ndarray  # [N_h, V] bool
    scores: dict  # what the candidates were ranked by: Paparazzo "eig" [V] and "B" [N_h, V]; RIS none
    chosen: tuple | None  # (horizon index i, view x) of the view the path goes to (None: no path found)
    path: np.ndarray | None  # [M, 2] the OMPL path from the agent, x y in metres


@dataclasses.dataclass(kw_only=True)
class _Plan:
    view: int  # index into the candidate views
    due: int  # the step the object is predicted where the view was placed
    goal: np.ndarray  # (x, y, yaw) of the view then
    waypoints: list  # still to reach
    done: bool
    unseen: int = 0  # steps on the way without seeing the object


class Paparazzo(ActiveMapping):
    """The paper's method: the view that minimises B = -w_eig EIG + w_sync |s_agent - (i - k)|."""

    name = "paparazzo"

    def reset(self, ctx: PolicyContext) -> None:
        super().reset(ctx)
        self._eig_last = None  # (step, EIG [V], the views it was computed for [V] bool) of the latest EIG

    def choose(self, inp: PolicyInput, steps: np.ndarray, feasible: np.ndarray, ms: dict) -> list:
        # a view never feasible over the horizon costs inf whatever its EIG; left at 0, it also
        # leaves the largest EIG, which B divides by, to the views that may be chosen
        wanted = feasible.any(0)
        if not wanted.any():
            return []
        t = time.perf_counter()
        last = self._eig_last
        if last is not None and inp.obs.step - last[0] <= self.cfg.eig_max_age and last[2][wanted].all():
            eig = last[1]
        else:
            eig = self.eig(inp, wanted)
            self._eig_last = (inp.obs.step, eig, wanted)
        ms["eig"] = 1e3 * (time.perf_counter() - t)
        B = sync_cost(eig, steps, self.cfg)
        B = np.where(feasible, B, np.inf)
        self._scores = {"eig": eig, "B": B}
        order = np.argsort(B, axis=None, kind="stable")
        order = order[np.isfinite(B.ravel()[order])]
        return [tuple(int(v) for v in np.unravel_index(k, B.shape)) for k in order]

    def eig(self, inp: PolicyInput, which: np.ndarray | None = None) -> np.ndarray:
        """FisherRF's EIG [V] of each candidate view against G_O's H_train, rendered at the
        reduced size (zeros where there is no model yet); with ``which`` [V] bool, of those
        views only (the others 0)."""
        model = inp.model
        out = np.zeros(len(self.views))
        if model is None or not len(model):
            return out
        import render  # Taichi: loaded only when a model is there to score
        from render import Camera

        cam = dataclasses.replace(self.ctx.camera, width=self.cfg.eig_size, height=self.cfg.eig_size)
        idx = np.arange(len(self.views)) if which is None else np.flatnonzero(which)
        cams = [Camera(K=cam.K, T_cam_world=np.linalg.inv(T), width=cam.width, height=cam.height)
                for T in self.views_in_O(inp.estimate.T_world_obj, idx)]
        g = model.gaussians()
        for k in range(0, len(cams), 15):  # [15, N, P] at a time bounds the memory
            out[idx[k:k + 15]] = render.eig(render.fisher(g, cams[k:k + 15]), model.H_train, self.cfg.eig_lambda)
        return out


    def views_in_O(self, T_world_O: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """The cameras T_O_cam [len(idx), 4, 4] of candidate views ``idx`` placed around the
        object at its estimated pose ``T_world_O``, in O (where G_O lives)."""
        world = propagate(self.views, planar(T_world_O)[None])[0]
        T_O_world = np.linalg.inv(T_world_O)
        cam = self.ctx.camera
        return np.array([T_O_world @ camera_pose(AgentPose(x=world[v][0], y=world[v][1], yaw=world[v][2]), cam)
                         for v in idx]).reshape(-1, 4, 4)


class RandomInformative(ActiveMapping):
    """RIS: a random feasible (i, x) among the N_h x |V| candidates, no EIG and no sync cost."""

    name = "ris"

    def choose(self, inp: PolicyInput, steps: np.ndarray, feasible: np.ndarray, ms: dict) -> list:
        idx = np.flatnonzero(feasible.ravel())
        if not len(idx):
            return []
        pick = self.ctx.rng.permutation(idx)
        return [tuple(int(v) for v in np.unravel_index(k, feasible.shape)) for k in pick]


POLICIES = {"rw": RandomWalk, "ris": RandomInformative, "to": TrackingOnly, "paparazzo": Paparazzo}
NEEDS_MODEL = {"paparazzo"}  # policies that read the Gaussian model


def make_policy(name: str, planner: PlannerConfig | None = None, tracking: TrackingConfig | None = None,
                random_walk: RandomWalkConfig | None = None) -> Policy:
    """A fresh policy by name, from the configs it reads (each the paper's where not given:
    ``planner`` for the Mapping Mode policies, ``tracking`` for those with a Tracking Mode,
    ``random_walk`` for RW); an unknown name is a ConfigError that lists the built ones."""
    if name not in POLICIES:
        raise ConfigError(f"unknown policy {name!r}; built: {sorted(POLICIES)}")
    cls = POLICIES[name]
    tracking = TrackingConfig() if tracking is None else tracking
    if issubclass(cls, ActiveMapping):
        return cls(tracking=tracking, planner=planner)
    if issubclass(cls, TrackingOnly):
        return cls(tracking)
    return cls(RandomWalkConfig() if random_walk is None else random_walk)
