"""Where to look from next, and how to get there: the pieces of Mapping Mode.

- ``PlanningMap``: the scene's floor grid inflated by the agent's radius (plus a margin),
  with the object's predicted footprints blocked; ``distance_field`` gives the geodesic
  distance from the agent to every cell at once (fast marching, scikit-fmm).
- ``ring_viewpoints``: the candidate views V in the object's frame, concentric rings of
  agent poses facing the object; ``propagate`` places them at each predicted object pose.
- ``agent_steps``: the discrete actions needed to reach a pose: forward steps along the
  distance field plus the 10 deg turns at the start and at the end.
- ``sync_cost``: B(x, i) = -w_eig EIG(x) / max EIG + w_sync |s_agent(x, i) - i| / N_h, the
  paper's weights; both terms lie in [0, 1] for a reachable, synchronised candidate.
- ``plan_path``: OMPL's RRTConnect on the inflated grid, re-seeded from the episode's
  stream at every call (so the same seed gives the same path), shortcut deterministically
  on the grid and every segment re-checked against it.

No clocks or I/O; the policies own the state between steps.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated

import numpy as np
from scipy import ndimage

from .config import Angle, ConfigError, Count, Domain, NonNegative, NonNegativeInt, Positive, checked
from .sim.agent import AgentConfig
from .sim.occupancy import OccupancyGrid

EXECUTIONS = ("blind", "keep_in_view")  # how Mapping Mode follows its path


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class PlannerConfig:
    """Mapping Mode's settings (the paper's where it gives them)."""

    radii: tuple[Positive, ...] = (1.2, 1.5, 1.8)  # candidate rings around the object, metres
    ring_step_deg: Annotated[float, Domain(0.0, 360.0, low_open=True)] = 12.0  # a candidate every this many deg
    horizon: Count = 60  # N_h: predicted object poses the candidates are propagated over
    w_eig: NonNegative = 0.8  # a view's cost: minus w_eig times its EIG over the best view's
    w_sync: NonNegative = 1.2  # plus w_sync times |the agent's arrival step - i| / N_h
    margin: NonNegative = 0.05  # clearance kept beyond the agent's radius, metres
    eig_size: Annotated[int, Domain(8, 512)] = 64  # px: the side of the images the candidates' Fisher is rendered at
    eig_lambda: Positive = 0.1  # FisherRF's regulariser on H_train
    eig_max_age: NonNegativeInt = 0  # a plan may reuse the EIG of a plan at most this many steps older (0: never);
    # the views are fixed in O, so only the model's few updates since then are missed
    ompl_iterations: Count = 10000  # OMPL's budget per path, in planner iterations (a time limit would make
    # the path depend on the machine's load)
    replan_shift: Positive = 0.3  # replan when the chosen view's predicted place moved this far, metres
    arrive: Positive = 0.15  # a waypoint is reached this close, metres
    turn_tol_deg: Angle = 6.0  # heading error tolerated before stepping forward
    look_after: NonNegativeInt = 0  # on the way, after this many steps without seeing the object, turn back
    # to it for a step (Tracking Mode's action) before going on; 0: never (the paper)
    execution: str = "keep_in_view"  # how a path is followed: blind (the paper: the object may leave the
    # image on the way) or keep_in_view (never take an action that turns it out of view; docs/benchmark.md)
    keep_in_view_deg: Annotated[float, Domain(0.0, 90.0, low_open=True, high_open=True)] = 30.0  # keep_in_view: never
    # take an action after which the object's centroid
    # would lie farther than this off the camera axis (step along the edge, or Tracking Mode's action, instead)

    def __post_init__(self):
        if not self.radii:
            raise ConfigError("planner.radii: need at least one ring")
        if self.execution not in EXECUTIONS:
            raise ConfigError(f"planner.execution: unknown {self.execution!r}; valid: {', '.join(EXECUTIONS)}")
        if not self.w_eig + self.w_sync > 0:  # every view would score 0: Mapping Mode would choose nothing
            raise ConfigError(f"planner: w_eig and w_sync cannot both be 0, got {self.w_eig}, {self.w_sync}")


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


# -- the map

class PlanningMap:
    """``blocked`` [ny, nx]: cells the agent's centre may not enter, on ``occ``'s grid."""

    def __init__(self, occ: OccupancyGrid, agent: AgentConfig, margin: float = 0.05):
        self.occ = occ
        self.agent = agent
        clear = ndimage.distance_transform_edt(~occ.occupied) * occ.resolution
        self.static = clear < agent.radius + margin + occ.half_diagonal
        self.blocked = self.static.copy()

    def block_discs(self, centres_xy: np.ndarray, radius: float) -> None:
        """Block every cell within ``radius`` of any of ``centres_xy`` [K, 2] (the object's
        predicted places, ``radius`` = its footprint's plus the agent's)."""
        occ = self.occ
        ny, nx = self.blocked.shape
        r_cells = int(math.ceil(radius / occ.resolution)) + 1
        for c in np.asarray(centres_xy, float).reshape(-1, 2):
            ix, iy = occ.cell_of(c[None])[0]
            x0, x1 = max(ix - r_cells, 0), min(ix + r_cells + 1, nx)
            y0, y1 = max(iy - r_cells, 0), min(iy + r_cells + 1, ny)
            if x0 >= x1 or y0 >= y1:
                continue
            gx, gy = np.meshgrid(np.arange(x0, x1), np.arange(y0, y1))
            d = np.hypot(*(occ.centres(gx, gy) - c).transpose(2, 0, 1))
            self.blocked[y0:y1, x0:x1] |= d <= radius

    def free(self, xy: np.ndarray) -> np.ndarray:
        """[N] bool: the points [N, 2] lie on the grid in unblocked cells."""
        ij = self.occ.cell_of(np.asarray(xy, float).reshape(-1, 2))
        ny, nx = self.blocked.shape
        inside = (ij[:, 0] >= 0) & (ij[:, 1] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] < ny)
        out = np.zeros(len(ij), bool)
        out[inside] = ~self.blocked[ij[inside, 1], ij[inside, 0]]
        return out

    def segment_free(self, a, b) -> bool:
        """The straight segment a -> b crosses no blocked cell (sampled every quarter cell)."""
        a, b = np.asarray(a, float), np.asarray(b, float)
        n = max(2, int(math.ceil(np.linalg.norm(b - a) / (0.25 * self.occ.resolution))) + 1)
        return bool(self.free(a + np.linspace(0, 1, n)[:, None] * (b - a)).all())

    def copy(self) -> PlanningMap:
        """The same map with its own ``blocked`` (the static part is shared)."""
        m = object.__new__(PlanningMap)
        m.occ, m.agent, m.static = self.occ, self.agent, self.static
        m.blocked = self.blocked.copy()
        return m

    def freed_at(self, xy, cells: int = 2) -> PlanningMap:
        """A copy with the cells within ``cells`` of ``xy`` unblocked: the agent may stand closer
        to an obstacle than the inflated map allows, and must be able to leave."""
        m = self.copy()
        ix, iy = self.occ.cell_of(np.asarray(xy, float)[None])[0]
        gx, gy = np.meshgrid(np.arange(ix - cells, ix + cells + 1), np.arange(iy - cells, iy + cells + 1))
        ny, nx = m.blocked.shape
        ok = (gx >= 0) & (gy >= 0) & (gx < nx) & (gy < ny) & ((gx - ix) ** 2 + (gy - iy) ** 2 <= cells * cells)
        m.blocked[gy[ok], gx[ok]] = False
        return m

    def distance_field(self, start_xy) -> np.ndarray:
        """Geodesic distance [ny, nx] in metres from ``start_xy`` through unblocked cells (inf
        where unreachable), by fast marching from the start's cell (freed with ``freed_at``)."""
        import skfmm

        occ = self.occ
        ix, iy = occ.cell_of(np.asarray(start_xy, float)[None])[0]
        ny, nx = self.blocked.shape
        if not (0 <= ix < nx and 0 <= iy < ny):
            return np.full((ny, nx), np.inf)
        blocked = self.freed_at(start_xy).blocked
        phi = np.ones((ny, nx))
        phi[iy, ix] = -1.0
        d = skfmm.distance(np.ma.MaskedArray(phi, blocked), dx=occ.resolution)
        d = np.asarray(np.ma.filled(d, np.inf), float)
        # the zero level set lies half a cell from the start cell's centre
        out = np.where(d > 0, d + 0.5 * occ.resolution, 0.0)
        out[blocked] = np.inf
        return out


def agent_steps(field: np.ndarray, occ: OccupancyGrid, agent_xy_yaw, goals: np.ndarray,
                agent: AgentConfig = AgentConfig()) -> np.ndarray:
    """Actions needed to stand at each goal (x, y, yaw) [..., 3] from the agent's (x, y, yaw):
    round(geodesic distance / forward step) forward steps, plus the turns to head off (towards
    the goal's bearing) and, on arrival, to face the goal's yaw (the path's last heading is read
    from the distance field's gradient). inf for an unreachable goal."""
    goals = np.asarray(goals, float)
    shape = goals.shape[:-1]
    g = goals.reshape(-1, 3)
    ax, ay, ayaw = agent_xy_yaw
    ij = occ.cell_of(g[:, :2])
    ny, nx = field.shape
    inside = (ij[:, 0] >= 0) & (ij[:, 1] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] < ny)
    d = np.full(len(g), np.inf)
    d[inside] = field[ij[inside, 1], ij[inside, 0]]
    turn = math.radians(agent.turn_deg)
    forward = np.round(d / agent.forward_m)
    bearing = np.arctan2(g[:, 1] - ay, g[:, 0] - ax)
    moving = forward > 0
    first = np.where(moving, np.abs(_wrap(bearing - ayaw)), 0.0)
    # heading on arrival: the direction the distance grows at the goal (the path's last leg)
    finite = np.where(np.isfinite(field), field, np.nan)
    gy, gx = np.gradient(finite, occ.resolution)
    arrive = bearing.copy()
    ok = inside & moving
    if ok.any():
        vx, vy = gx[ij[ok, 1], ij[ok, 0]], gy[ij[ok, 1], ij[ok, 0]]
        good = np.isfinite(vx) & np.isfinite(vy) & (np.hypot(vx, vy) > 1e-6)
        idx = np.flatnonzero(ok)[good]
        arrive[idx] = np.arctan2(vy[good], vx[good])
    arrive = np.where(moving, arrive, ayaw)
    last = np.abs(_wrap(g[:, 2] - arrive))
    steps = forward + np.round(first / turn) + np.round(last / turn)
    return np.where(np.isfinite(d), steps, np.inf).reshape(shape)


# -- the candidate views

def ring_viewpoints(cfg: PlannerConfig = PlannerConfig()) -> np.ndarray:
    """Candidate agent poses (x, y, yaw) [R * A, 3] in the object's planar frame: on each ring,
    one every ``ring_step_deg`` of azimuth, each facing the object's centre."""
    az = np.radians(np.arange(0.0, 360.0, cfg.ring_step_deg))
    out = [np.stack([r * np.cos(az), r * np.sin(az), _wrap(az + np.pi)], 1) for r in cfg.radii]
    return np.concatenate(out)


def planar(T_world_obj: np.ndarray) -> np.ndarray:
    """(x, y, yaw) [..., 3] of poses [..., 4, 4] (yaw of the x axis in the floor plane)."""
    T = np.asarray(T_world_obj)
    return np.stack([T[..., 0, 3], T[..., 1, 3], np.arctan2(T[..., 1, 0], T[..., 0, 0])], -1)


def propagate(views: np.ndarray, object_xy_yaw: np.ndarray) -> np.ndarray:
    """The views [V, 3] placed at each object pose (x, y, yaw) [N, 3]: world poses [N, V, 3]."""
    o = np.asarray(object_xy_yaw, float).reshape(-1, 3)
    c, s = np.cos(o[:, 2])[:, None], np.sin(o[:, 2])[:, None]
    x = o[:, :1] + c * views[None, :, 0] - s * views[None, :, 1]
    y = o[:, 1:2] + s * views[None, :, 0] + c * views[None, :, 1]
    return np.stack([x, y, _wrap(views[None, :, 2] + o[:, 2:3])], -1)


def sync_cost(eig: np.ndarray, steps: np.ndarray, cfg: PlannerConfig = PlannerConfig()) -> np.ndarray:
    """B [N_h, V] for the views' EIG [V] and the agent steps [N_h, V] to reach view x at the
    predicted pose i + 1 steps ahead; inf where unreachable. EIG is divided by its largest value
    (0 for all when nothing is informative; Paparazzo gives 0 for the views never feasible, so
    the largest is over those it may choose) and the mismatch |s - (i + 1)| by N_h."""
    eig = np.asarray(eig, float)
    top = float(eig.max()) if eig.size and eig.max() > 0 else 1.0
    ahead = np.arange(1, steps.shape[0] + 1, dtype=float)[:, None]
    B = -cfg.w_eig * (eig / top)[None, :] + cfg.w_sync * np.abs(steps - ahead) / cfg.horizon
    return np.where(np.isfinite(steps), B, np.inf)


# -- paths

def plan_path(m: PlanningMap, start_xy, goal_xy, seed: int, iterations: int = 10000) -> np.ndarray | None:
    """Waypoints [K, 2] from start to goal through unblocked cells, or None (no path found in
    ``iterations`` of the planner, or the goal is blocked). OMPL's RRTConnect in the plane, then shortcut on the
    grid; every returned segment is free on the grid."""
    start, goal = np.asarray(start_xy, float), np.asarray(goal_xy, float)
    m = m.freed_at(start)
    if not m.free(goal[None])[0]:
        return None
    if m.segment_free(start, goal):
        return np.stack([start, goal])
    raw = _ompl_path(m, start, goal, seed, iterations)
    if raw is None:
        return None
    path = _shortcut(m, raw)
    if not all(m.segment_free(a, b) for a, b in zip(path[:-1], path[1:])):
        return None
    return path


def _ompl_path(m: PlanningMap, start, goal, seed: int, iterations: int) -> np.ndarray | None:
    from ompl import base as ob
    from ompl import geometric as og
    from ompl import util as ou

    ou.setLogLevel(ou.LogLevel.LOG_NONE)
    ou.RNG.setSeed(int(seed) % (2**31 - 1) + 1)  # the planner below draws its seeds from here
    occ = m.occ
    ny, nx = m.blocked.shape
    space = ob.RealVectorStateSpace(2)
    b = ob.RealVectorBounds(2)
    b.setLow(0, float(occ.origin[0]))
    b.setHigh(0, float(occ.origin[0] + nx * occ.resolution))
    b.setLow(1, float(occ.origin[1]))
    b.setHigh(1, float(occ.origin[1] + ny * occ.resolution))
    space.setBounds(b)
    ss = og.SimpleSetup(space)
    blocked = m.blocked

    def valid(state) -> bool:
        ix = int(math.floor((state[0] - occ.origin[0]) / occ.resolution))
        iy = int(math.floor((state[1] - occ.origin[1]) / occ.resolution))
        return 0 <= ix < nx and 0 <= iy < ny and not blocked[iy, ix]

    ss.setStateValidityChecker(valid)
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(0.25 / max(nx, ny))  # a quarter cell, as a share of the extent
    s, g = space.allocState(), space.allocState()
    s[0], s[1] = float(start[0]), float(start[1])
    g[0], g[1] = float(goal[0]), float(goal[1])
    ss.setStartAndGoalStates(s, g)
    ss.setPlanner(og.RRTConnect(si))
    done = [0]

    def spent() -> bool:
        done[0] += 1
        return done[0] > iterations

    ss.solve(ob.PlannerTerminationCondition(spent))
    if not ss.haveExactSolutionPath():
        return None
    p = ss.getSolutionPath()
    return np.array([(p.getState(i)[0], p.getState(i)[1]) for i in range(p.getStateCount())])


def _shortcut(m: PlanningMap, path: np.ndarray) -> np.ndarray:
    """Greedy line-of-sight shortcutting: from each kept waypoint, on to the farthest later one
    in free sight."""
    out = [path[0]]
    i = 0
    while i < len(path) - 1:
        j = len(path) - 1
        while j > i + 1 and not m.segment_free(path[i], path[j]):
            j -= 1
        out.append(path[j])
        i = j
    return np.array(out)
