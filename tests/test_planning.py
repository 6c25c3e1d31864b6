"""Mapping Mode's pieces: candidate rings, agent steps, the synchronisation cost, OMPL paths."""

import math

import numpy as np

from graphs import EstimatorConfig, make_estimator
from pz.geometry import planar_pose
from pz.planning import PlannerConfig, PlanningMap, agent_steps, plan_path, propagate, ring_viewpoints, sync_cost
from pz.policies import PolicyContext, PolicyInput, RandomInformative
from pz.sim import AgentConfig, AgentPose, CameraConfig, camera_pose
from pz.sim.occupancy import OccupancyGrid

RES = 0.05


def _grid(ny, nx, walls=()):
    occ = np.zeros((ny, nx), bool)
    occ[0, :] = occ[-1, :] = occ[:, 0] = occ[:, -1] = True
    for (y0, y1, x0, x1) in walls:
        occ[y0:y1, x0:x1] = True
    return OccupancyGrid(occupied=occ, origin=np.array([0.0, 0.0]), resolution=RES)


def _frame(agent, cam, mask=None, depth=None):
    """A black frame seen from ``agent``, with the object's ``mask`` and its ``depth`` where given."""
    from pz.sim import Observation

    shape = (cam.height, cam.width)
    return Observation(step=0, rgb=np.zeros((*shape, 3), np.uint8),
                       depth=np.zeros(shape, np.float32) if depth is None else depth.astype(np.float32),
                       mask=np.zeros(shape, bool) if mask is None else mask, T_world_cam=camera_pose(agent, cam),
                       K=cam.K, agent=agent, collided=False)


def _mapping_input(obs, est, seen: bool) -> PolicyInput:
    """What a Mapping Mode policy reads with the gate confident, the object seen (and registered) or not."""
    return PolicyInput(obs=obs, detected=seen, registered=seen, estimate=est.state(), mapping=True,
                       forecast=est.predict_ahead, model=None, object_radius=0.3)


def test_the_rings_hold_90_views_on_three_radii_all_facing_the_object():
    v = ring_viewpoints()
    assert v.shape == (90, 3)
    r = np.hypot(v[:, 0], v[:, 1])
    assert sorted(set(np.round(r, 9))) == [1.2, 1.5, 1.8] and all(
        (np.round(r, 9) == x).sum() == 30 for x in (1.2, 1.5, 1.8)
    )
    to_centre = np.arctan2(-v[:, 1], -v[:, 0])
    assert np.abs(np.angle(np.exp(1j * (v[:, 2] - to_centre)))).max() < 1e-9
    az = np.degrees(np.arctan2(v[:30, 1], v[:30, 0])) % 360
    np.testing.assert_allclose(np.diff(np.sort(az)), 12.0)


def test_views_move_and_turn_with_the_predicted_object():
    v = ring_viewpoints()
    w = propagate(v, np.array([[2.0, 1.0, math.pi / 2]]))[0]
    np.testing.assert_allclose(np.hypot(w[:, 0] - 2.0, w[:, 1] - 1.0), np.hypot(v[:, 0], v[:, 1]))
    np.testing.assert_allclose(w[0, :2], (2.0, 2.2), atol=1e-9)  # the +x view, turned a quarter
    to_centre = np.arctan2(1.0 - w[:, 1], 2.0 - w[:, 0])
    assert np.abs(np.angle(np.exp(1j * (w[:, 2] - to_centre)))).max() < 1e-9


def test_agent_steps_along_a_corridor_count_the_forward_steps_and_the_turns():
    occ = _grid(20, 140)  # a 7 m x 1 m corridor (walls included)
    m = PlanningMap(occ, AgentConfig())
    field = m.distance_field((0.6, 0.5))
    goals = np.array([[3.6, 0.5, 0.0], [3.6, 0.5, math.pi], [0.6, 0.5, math.pi / 2], [3.6, 0.5, math.pi / 2]])
    s = agent_steps(field, occ, (0.6, 0.5, 0.0), goals)
    # 3 m at 0.15 m a step is 20 forward steps; turning round is 18 turns of 10 deg, a quarter 9
    assert abs(s[0] - 20) <= 1 and abs(s[1] - 38) <= 1 and s[2] == 9 and abs(s[3] - 29) <= 1
    s_back = agent_steps(field, occ, (0.6, 0.5, math.pi), goals[:1])  # facing away: turn round first
    assert abs(s_back[0] - 38) <= 1


def test_a_goal_behind_a_wall_costs_the_way_round():
    occ = _grid(60, 120, walls=[(0, 30, 60, 62)])  # a wall from the bottom to mid-height at x = 3 m
    m = PlanningMap(occ, AgentConfig())
    s = agent_steps(m.distance_field((1.0, 0.5)), occ, (1.0, 0.5, 0.0), np.array([[5.0, 0.5, 0.0]]))[0]
    straight = 4.0 / 0.15
    assert s > straight + 5  # the detour over the wall's end and its turns


def test_the_cost_prefers_the_view_reachable_in_time_over_the_most_informative_one():
    cfg = PlannerConfig()
    ahead = np.arange(1, cfg.horizon + 1, dtype=float)
    steps = np.stack([ahead + 50.0, ahead], 1)  # view 0 is always 50 steps late; view 1 in time
    eig = np.array([1.0, 0.6])  # view 0 is the more informative
    B = sync_cost(eig, steps, cfg)
    assert np.unravel_index(np.argmin(B), B.shape)[1] == 1
    blind = sync_cost(eig, steps, PlannerConfig(w_sync=0.0))
    assert np.unravel_index(np.argmin(blind), blind.shape)[1] == 0  # without the sync term it would go for view 0
    assert np.isinf(sync_cost(eig, np.full_like(steps, np.inf), cfg)).all()


def test_ompl_paths_never_cross_occupied_cells():
    rng = np.random.default_rng(0)
    walls = [(0, 40, 30, 33), (20, 60, 60, 63), (0, 35, 90, 93)]
    occ = _grid(60, 120, walls)
    m = PlanningMap(occ, AgentConfig())
    found = 0
    for k in range(12):
        a, b = rng.uniform((0.3, 0.3), (5.7, 2.7), (2, 2))
        if not (m.free(a[None])[0] and m.free(b[None])[0]):
            continue
        path = plan_path(m, a, b, seed=k)
        if path is None:
            continue
        found += 1
        np.testing.assert_allclose(path[0], a)
        np.testing.assert_allclose(path[-1], b)
        for p, q in zip(path[:-1], path[1:]):
            pts = p + np.linspace(0, 1, 400)[:, None] * (q - p)
            ij = occ.cell_of(pts)
            assert not occ.occupied[ij[:, 1], ij[:, 0]].any()
            assert m.segment_free(p, q)
    assert found >= 5


def test_the_same_seed_gives_the_same_path():
    occ = _grid(60, 120, [(0, 30, 60, 62)])
    m = PlanningMap(occ, AgentConfig())
    a = plan_path(m, (1.0, 0.5), (5.0, 0.5), seed=7)
    b = plan_path(m, (1.0, 0.5), (5.0, 0.5), seed=7)
    assert a is not None and np.array_equal(a, b)


def _comb() -> PlanningMap:
    """Five walls across a 7 m x 4 m room, their gaps at alternate ends."""
    walls = [(0, 60, x, x + 2) if k % 2 == 0 else (20, 80, x, x + 2) for k, x in enumerate(range(20, 120, 20))]
    return PlanningMap(_grid(80, 140, walls), AgentConfig())


def test_the_search_budget_is_counted_in_iterations():
    m = _comb()
    assert plan_path(m, (0.5, 2.0), (6.5, 2.0), seed=3, iterations=5) is None  # the way round needs more
    a = plan_path(m, (0.5, 2.0), (6.5, 2.0), seed=3, iterations=10000)
    b = plan_path(m, (0.5, 2.0), (6.5, 2.0), seed=3, iterations=10000)
    assert a is not None and np.array_equal(a, b)


def test_a_path_does_not_depend_on_how_busy_the_machine_is():
    """The planner's budget is counted in iterations: a search starved of Python's lock by a busy
    thread (as a recorder's is) ends where an unhindered one does."""
    import threading

    m = _comb()
    calm = plan_path(m, (0.5, 2.0), (6.5, 2.0), seed=3)
    stop = threading.Event()

    def busy():
        while not stop.is_set():
            sum(i * i for i in range(1000))

    t = threading.Thread(target=busy)
    t.start()
    try:
        busy_path = plan_path(m, (0.5, 2.0), (6.5, 2.0), seed=3)
    finally:
        stop.set()
        t.join()
    assert calm is not None and busy_path is not None and np.array_equal(calm, busy_path)


def test_an_unreachable_goal_gives_no_path_and_no_exception():
    occ = _grid(60, 120, [(0, 60, 60, 62)])  # a wall across the whole room
    m = PlanningMap(occ, AgentConfig())
    assert plan_path(m, (1.0, 1.5), (5.0, 1.5), seed=1, iterations=2000) is None
    assert plan_path(m, (1.0, 1.5), (3.05, 1.5), seed=1) is None  # inside the wall
    assert np.isinf(m.distance_field((1.0, 1.5))[30, 100])


def test_mapping_mode_with_no_feasible_view_falls_back_to_tracking():
    occ = _grid(16, 16)  # a 0.8 m box: no candidate view fits
    agent = AgentPose(x=0.4, y=0.4, yaw=0.0)
    est = make_estimator(EstimatorConfig())
    est.initialise(planar_pose(5.0, 5.0, 0.0, 0.3))  # far outside the box: every view is off the map
    pol = RandomInformative()
    cam = CameraConfig(width=32, height=32)
    pol.reset(PolicyContext(occupancy=occ, agent=AgentConfig(), camera=cam, rng=np.random.default_rng(0)))

    obs = _frame(agent, cam)
    a = pol.act(_mapping_input(obs, est, seen=False))
    assert pol.mode == "mapping" and pol.fallbacks == 1 and pol.plan is None
    assert a == pol.tracker.act(PolicyInput(obs=obs, detected=False, registered=False, estimate=est.state()))


def test_with_look_after_the_agent_turns_back_to_an_unseen_object_on_the_way():
    from pz.planning import PlannerConfig
    from pz.policies import _Plan
    from pz.sim import Action

    occ = _grid(80, 80)
    cam = CameraConfig(width=32, height=32)
    est = make_estimator(EstimatorConfig())
    est.initialise(planar_pose(2.0, 3.5, 0.0, 0.3))  # to the agent's left
    agent = AgentPose(x=2.0, y=2.0, yaw=0.0)
    obs = _frame(agent, cam)
    unseen = _mapping_input(obs, est, seen=False)
    actions = {}
    for look in (0, 2):
        pol = RandomInformative(planner=PlannerConfig(look_after=look, execution="blind"))
        pol.reset(PolicyContext(occupancy=occ, agent=AgentConfig(), camera=cam, rng=np.random.default_rng(0)))
        pol.plan = _Plan(
            view=0, due=30, goal=np.array([3.5, 2.0, 0.0]), waypoints=[np.array([3.5, 2.0])], done=False
        )  # straight ahead
        actions[look] = [pol._follow(unseen) for _ in range(3)]
    assert actions[0] == [Action.FORWARD] * 3  # the paper's way: on along the path
    assert actions[2] == [Action.FORWARD, Action.TURN_LEFT, Action.TURN_LEFT]  # from the second unseen step: look


def test_keeping_the_object_in_view_refuses_a_path_turn_that_would_lose_it():
    from pz.planning import PlannerConfig
    from pz.policies import _Plan
    from pz.sim import Action

    occ = _grid(80, 80)
    cam = CameraConfig(width=32, height=32)
    est = make_estimator(EstimatorConfig())
    est.initialise(planar_pose(3.5, 2.9, 0.0, 0.3))
    agent = AgentPose(x=1.0, y=2.0, yaw=0.0)

    def seen(depth):  # the object in one image column left of the centre, about 25 deg off the axis
        mask = np.zeros((32, 32), bool)
        mask[12:20, 8] = True
        return _mapping_input(_frame(agent, cam, mask, np.where(mask, depth, 0)), est, seen=True)

    def first_action(keep, inp):
        execution = {"execution": "blind"} if keep == 0.0 else {"keep_in_view_deg": keep}
        pol = RandomInformative(planner=PlannerConfig(**execution))
        pol.reset(PolicyContext(occupancy=occ, agent=AgentConfig(), camera=cam, rng=np.random.default_rng(0)))
        pol.plan = _Plan(
            view=0, due=30, goal=np.array([1.0, 0.5, 0.0]), waypoints=[np.array([1.0, 0.5])], done=False
        )  # to the right
        return pol._follow(inp), pol

    assert first_action(0.0, seen(2.5))[0] == Action.TURN_RIGHT  # blind: the path's turn
    # a turn right would put the object 35 deg off the axis: on along the edge of the view instead
    assert first_action(30.0, seen(2.5))[0] == Action.FORWARD
    # ... unless that would come closer than Tracking Mode's near limit: then Tracking Mode's action
    a, pol = first_action(30.0, seen(1.0))
    assert a == Action.TURN_LEFT == pol.tracker.act(seen(1.0))


def test_paparazzo_scores_the_unseen_side_of_the_object_above_the_side_it_was_trained_on():
    from pz.gsmodel import GaussianModel, GaussianModelConfig
    from pz.mapper import MapperConfig, ObjectMapper
    from pz.policies import Paparazzo
    from tests.test_registration import _sequence

    frames = _sequence("crate", 1)
    m = ObjectMapper(MapperConfig(gaussian_model=False))
    obs = frames[0][0]
    m.step(obs.step, obs.rgb, obs.depth, obs.mask, obs.K, obs.T_world_cam)
    kf = next(iter(m.keyframes))
    model = GaussianModel(GaussianModelConfig(iterations=0))
    model.initialise(kf)
    model.update(kf, [])  # H_train from the one view
    pol = Paparazzo()
    pol.reset(PolicyContext(occupancy=_grid(200, 200), agent=AgentConfig(), camera=CameraConfig(width=64, height=64),
                            rng=np.random.default_rng(0)))

    class _At:  # the estimate: O where the world is
        T_world_obj = np.eye(4)

    inp = PolicyInput(obs=obs, detected=True, registered=True, estimate=_At(), mapping=True, forecast=None,
                      model=model, object_radius=0.3)
    eig = pol.eig(inp)
    seen = math.atan2(kf.T_obj_cam[1, 3], kf.T_obj_cam[0, 3])  # the trained camera's azimuth in O
    az = np.arctan2(pol.views[:, 1], pol.views[:, 0])
    off = np.abs((az - seen + np.pi) % (2 * np.pi) - np.pi)
    assert eig.shape == (90,) and np.all(eig >= 0)
    assert eig[off > math.radians(120)].mean() > 1.5 * eig[off < math.radians(30)].mean()  # measured: 2.4 times

    # the EIG of some views only is the full EIG at those views (a fast path: fewer renders)
    which = np.zeros(90, bool)
    which[::7] = True
    part = pol.eig(inp, which)
    assert np.allclose(part[which], eig[which], rtol=1e-5) and not part[~which].any()


def test_paparazzo_computes_no_eig_without_a_feasible_view_and_reuses_a_recent_one(monkeypatch):
    from pz.planning import PlannerConfig
    from pz.policies import Paparazzo

    calls = []
    pol = Paparazzo(planner=PlannerConfig(eig_max_age=3))
    pol.reset(
        PolicyContext(
            occupancy=_grid(50, 50),
            agent=AgentConfig(),
            camera=CameraConfig(width=64, height=64),
            rng=np.random.default_rng(0),
        )
    )
    monkeypatch.setattr(pol, "eig", lambda inp, which=None: calls.append(inp.obs.step) or np.arange(90.0))

    class _Obs:
        def __init__(self, step):
            self.step = step

    class _Inp:
        def __init__(self, step):
            self.obs = _Obs(step)

    steps = np.zeros((5, 90))
    none = np.zeros((5, 90), bool)
    assert pol.choose(_Inp(0), steps, none, {}) == [] and calls == []  # nothing feasible: no EIG at all
    some = none.copy()
    some[2, 10:20] = True
    for step in (1, 2, 4, 5):
        ranked = pol.choose(_Inp(step), steps, some, {})
        assert ranked[0] == (2, 19)  # the highest EIG among the feasible views
    assert calls == [1, 5]  # reused at steps 2 and 4 (at most 3 steps old), computed again at 5
    wider = some.copy()
    wider[3, 30] = True  # a view the last EIG did not score: computed afresh
    pol.choose(_Inp(6), steps, wider, {})
    assert calls == [1, 5, 6]
