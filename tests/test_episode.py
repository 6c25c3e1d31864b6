"""Episodes and the baseline policies: reproducible, scored as documented, acting as specified."""

import dataclasses
import math

import numpy as np
import pytest

from pz.config import ConfigError
from pz.episode import EpisodeConfig, run_episode
from pz.mapper import MapperConfig
from pz.perception import PerceptionConfig
from pz.pipeline import PipelineConfig
from pz.policies import POLICIES, PolicyContext, PolicyInput, RandomWalk, TrackingOnly, make_policy
from pz.sim import Action, AgentPose, CameraConfig, MotionConfig, SimConfig, World, camera_pose
from tests.conftest import floor_scene

SIZE = 128
CFG = EpisodeConfig(steps=14)
PIPE = PipelineConfig(mapper=MapperConfig(perception=PerceptionConfig(min_points=40), cloud_voxel=0.01,
                                          gaussian_model=False))


@pytest.fixture(scope="module")
def world():
    return World(SimConfig(object="jug", motion=MotionConfig(kind="cbb"), camera=CameraConfig(width=SIZE, height=SIZE)),
                 scene=floor_scene())


def _same(a, b) -> bool:
    return (a.coverage == b.coverage and a.completeness_cm == b.completeness_cm and a.auc == b.auc
            and np.array_equal(a.curve, b.curve) and np.array_equal(a.actions, b.actions)
            and np.array_equal(a.T_world_obj_est, b.T_world_obj_est, equal_nan=True))


@pytest.mark.parametrize("method", ["rw", "to", "ris"])
def test_a_method_that_does_not_read_the_gaussian_model_gives_the_same_numbers_without_it(world, method):
    """The shortcut the presets take (the model built only for methods that read it) is exact."""
    with_model = dataclasses.replace(PIPE, mapper=dataclasses.replace(PIPE.mapper, gaussian_model=True))
    a = run_episode(world, make_policy(method), 3, CFG, with_model)
    b = run_episode(world, make_policy(method), 3, CFG, PIPE)
    assert a.measured > 0 and _same(a, b)


@pytest.mark.parametrize("method", sorted(POLICIES))
def test_the_same_seed_gives_the_same_episode_and_numbers(world, method):
    a = run_episode(world, make_policy(method), 5, CFG, PIPE)
    b = run_episode(world, make_policy(method), 5, CFG, PIPE)
    assert a.first_detection == 0 and a.measured > 0
    assert _same(a, b)


def test_another_seed_gives_another_episode(world):
    a = run_episode(world, make_policy("rw"), 5, CFG, PIPE)
    b = run_episode(world, make_policy("rw"), 6, CFG, PIPE)
    assert not np.array_equal(a.T_world_obj_true, b.T_world_obj_true)


def test_a_sparser_curve_is_exact_where_scored_and_changes_nothing_else(world):
    full = run_episode(world, make_policy("to"), 2, CFG, PIPE)
    sparse = run_episode(world, make_policy("to"), 2, dataclasses.replace(CFG, curve_every=4), PIPE)
    k = np.flatnonzero(sparse.scored)
    assert set(k) >= {0, 4, 8, 12, CFG.steps - 1} and len(k) < CFG.steps
    np.testing.assert_array_equal(sparse.curve[k], full.curve[k])
    assert (sparse.coverage, sparse.completeness_cm) == (full.coverage, full.completeness_cm)
    np.testing.assert_array_equal(sparse.actions, full.actions)
    assert abs(sparse.auc - full.auc) < 0.05


@pytest.mark.parametrize("frozen", [False, True])
def test_a_curve_point_where_p_is_unchanged_reuses_the_last_score_and_equals_a_fresh_one(world, monkeypatch, frozen):
    """The curve re-scores P only when a merge changed it since the last score, and then from the
    voxels that changed (``CoverageTracker``). Held to the slow twin that searches all of P afresh
    at every curve step, on an episode that registers and on one whose registrations are all
    refused (P frozen after the first frame)."""
    import pz.episode
    from pz.config import merged
    from pz.metrics import coverage_bounded, to_truth_frame
    from pz.registration import RegistrationConfig

    cfg, pipe = dataclasses.replace(CFG, curve_every=2), PIPE
    if frozen:  # an alignment constrained beyond any frame's: never met, so nothing merges
        pipe = dataclasses.replace(pipe, mapper=dataclasses.replace(pipe.mapper, registration=merged(
            RegistrationConfig(), {"accept": {"constraint": 1e9, "pinned_z": 1e9}})))
    calls = []
    score, tracked = pz.episode.reconstruction_scores, pz.episode.CoverageTracker.coverage
    monkeypatch.setattr(pz.episode, "reconstruction_scores", lambda *a, **k: calls.append(1) or score(*a, **k))
    monkeypatch.setattr(pz.episode.CoverageTracker, "coverage", lambda *a: calls.append(1) or tracked(*a))
    fast = run_episode(world, make_policy("to"), 0, cfg, pipe)  # seed 0: an episode whose frames register
    n_fast = len(calls)

    class FullSearch:
        def __init__(self, gt, tau):
            self.gt, self.tau = gt, tau

        def coverage(self, cloud, T_world_O, T_world_true):
            calls.append(1)
            return coverage_bounded(self.gt, to_truth_frame(cloud.points, T_world_O, T_world_true), self.tau)

    class Fresh(pz.episode.Scorer):
        def score(self, *a):
            self._last = (-1, 0.0)  # P's version never matches
            return super().score(*a)

    monkeypatch.setattr(pz.episode, "CoverageTracker", FullSearch)
    monkeypatch.setattr(pz.episode, "Scorer", Fresh)
    slow = run_episode(world, make_policy("to"), 0, cfg, pipe)
    n_slow = len(calls) - n_fast
    assert _same(fast, slow) and np.array_equal(fast.scored, slow.scored)
    assert fast.first_detection == 0 and n_slow == int(fast.scored.sum())  # the twin scores every curve step
    if frozen:
        assert fast.measured == 0 and n_fast == 2  # the first detection and the last step
    else:
        assert fast.measured > 0 and n_fast <= n_slow


def test_without_a_detection_coverage_stays_zero_and_completeness_is_infinite(world):
    blind = dataclasses.replace(
        PIPE, mapper=dataclasses.replace(PIPE.mapper, perception=PerceptionConfig(min_points=10**7))
    )
    r = run_episode(world, make_policy("to"), 5, CFG, blind)
    assert r.first_detection == -1 and not r.detected.any()
    assert r.coverage == 0.0 and r.auc == 0.0 and math.isinf(r.completeness_cm) and not r.curve.any()
    assert np.isnan(r.T_world_obj_est).all() and np.isnan(r.uncertainty).all()


def test_the_final_point_cloud_is_kept_in_the_true_frame_it_was_scored_in(world):
    from pz.metrics import coverage

    r = run_episode(world, make_policy("to"), 2, CFG, PIPE)
    assert r.first_detection >= 0 and len(r.points) == len(r.colors) > 0
    assert coverage(world.truth().gt_points, r.points, CFG.tau) == pytest.approx(r.coverage, abs=1e-9)
    assert r.colors.min() >= 0.0 and r.colors.max() <= 1.0


def test_the_record_has_one_entry_per_step(world):
    r = run_episode(world, make_policy("rw"), 1, CFG, PIPE)
    n = CFG.steps
    assert len(r.curve) == len(r.modes) == len(r.nis) == len(r.agent_xy_yaw) == n and len(r.actions) == n - 1
    assert set(r.times_ms) == {"sim", "mapper", "estimator", "scoring", "policy"}
    assert all(len(v) == n for v in r.times_ms.values())
    assert r.summary()["measured"] == r.measured == int(np.isfinite(r.nis).sum())



@pytest.mark.parametrize("frozen", [False, True])
def test_every_frame_that_saw_the_object_is_counted_once_as_registered_refused_or_not_tried(world, frozen):
    """The row's registration counts add up to the frames that saw the object (the first one
    fixes O); the voxels merged are P's size; an episode whose registrations are all refused
    counts them by reason."""
    from pz.config import merged
    from pz.registration import REFUSALS, RegistrationConfig

    pipe = PIPE
    if frozen:  # an alignment constrained beyond any frame's: every registration refused as degenerate
        pipe = dataclasses.replace(pipe, mapper=dataclasses.replace(pipe.mapper, registration=merged(
            RegistrationConfig(), {"accept": {"constraint": 1e9, "pinned_z": 1e9}})))
    r = run_episode(world, make_policy("to"), 0, CFG, pipe)
    s = r.summary()
    refused = sum(s[f"refused_{k}"] for k in REFUSALS)
    assert r.first_detection >= 0
    assert 1 + s["measured"] + refused + s["unregistered_lost"] == s["detected"] == int(r.detected.sum())
    assert s["new_points"] == len(r.points)
    if frozen:
        assert s["measured"] == 0 and s["refused_degenerate"] + s["refused_overlap"] > 0
    else:
        assert s["measured"] > 0

# -- the policies on hand-made inputs

def _obs(world, mask_cols=None, depth=2.0, agent=AgentPose(x=0.0, y=0.0, yaw=0.0), collided=False):
    o = world.reset(0)
    mask = np.zeros((SIZE, SIZE), bool)
    if mask_cols is not None:
        mask[50:78, mask_cols[0]:mask_cols[1]] = True
    d = np.where(mask, depth, 0).astype(np.float32)
    return dataclasses.replace(o, mask=mask, depth=d, agent=agent, collided=collided,
                               T_world_cam=camera_pose(agent, world.cfg.camera))


def _ctx(world, scene=None, seed=0):
    occ = (scene or world.scene).occupancy
    return PolicyContext(occupancy=occ, agent=world.cfg.agent, camera=world.cfg.camera, rng=np.random.default_rng(seed))


def test_tracking_turns_towards_the_mask_then_closes_in_then_holds(world):
    to = TrackingOnly()
    to.reset(_ctx(world))
    left, right, centre = (5, 25), (100, 120), (54, 74)
    assert to.act(PolicyInput(obs=_obs(world, left), detected=True, registered=True, estimate=None)) == Action.TURN_LEFT
    assert (
        to.act(PolicyInput(obs=_obs(world, right), detected=True, registered=True, estimate=None)) == Action.TURN_RIGHT
    )
    assert (
        to.act(PolicyInput(obs=_obs(world, centre, depth=4.0), detected=True, registered=True, estimate=None))
        == Action.FORWARD
    )
    assert (
        to.act(PolicyInput(obs=_obs(world, centre, depth=1.2), detected=True, registered=True, estimate=None))
        == Action.STAY
    )


def test_tracking_turns_towards_the_prediction_when_the_object_is_out_of_sight(world):
    from graphs import ObjectState
    from pz.geometry import planar_pose

    to = TrackingOnly()
    to.reset(_ctx(world))
    behind_left = ObjectState(T_world_obj=planar_pose(-1.0, 1.5, 0.0), twist=np.zeros(6), P=np.eye(12))
    assert (
        to.act(PolicyInput(obs=_obs(world), detected=False, registered=False, estimate=behind_left)) == Action.TURN_LEFT
    )
    ahead_far = ObjectState(T_world_obj=planar_pose(4.0, 0.0, 0.0), twist=np.zeros(6), P=np.eye(12))
    assert to.act(PolicyInput(obs=_obs(world), detected=False, registered=False, estimate=ahead_far)) == Action.FORWARD
    assert (
        to.act(PolicyInput(obs=_obs(world), detected=False, registered=False, estimate=None)) == Action.TURN_LEFT
    )  # never seen: search


def test_tracking_searches_a_full_circle_when_the_object_is_not_where_it_was_predicted(world):
    from graphs import ObjectState
    from pz.geometry import planar_pose

    to = TrackingOnly()
    to.reset(_ctx(world))
    to.act(
        PolicyInput(obs=_obs(world, (100, 120)), detected=True, registered=True, estimate=None)
    )  # last seen right of the centre
    ahead = ObjectState(
        T_world_obj=planar_pose(2.0, 0.0, 0.0), twist=np.zeros(6), P=np.eye(12)
    )  # predicted in view, not there
    acts = [to.act(PolicyInput(obs=_obs(world), detected=False, registered=False, estimate=ahead)) for _ in range(40)]
    after = to.cfg.search_after
    assert acts[: after - 1] == [Action.STAY] * (after - 1)  # facing the prediction, at tracking distance
    circle = 36  # 360 / 10 deg
    assert acts[after - 1:after - 1 + circle] == [Action.TURN_RIGHT] * circle  # towards where it was last seen
    assert acts[after - 1 + circle] == Action.STAY  # then the prediction again
    assert (
        to.act(PolicyInput(obs=_obs(world, (54, 74), depth=4.0), detected=True, registered=True, estimate=None))
        == Action.FORWARD
    )
    never = TrackingOnly(dataclasses.replace(to.cfg, search_after=0))
    never.reset(_ctx(world))
    assert {
        never.act(PolicyInput(obs=_obs(world), detected=False, registered=False, estimate=ahead)) for _ in range(40)
    } == {Action.STAY}


def test_the_random_walk_never_steps_into_a_known_obstacle_and_walks_freely_elsewhere(world):
    # a wall 0.25 m ahead of the agent's centre: a 0.15 m step would put its 0.18 m body into it
    walled = floor_scene(obstacle=((0.25, -2.0, 0.0), (0.5, 2.0, 1.0)))
    rw = RandomWalk()
    rw.reset(_ctx(world, walled, seed=1))
    facing = [rw.act(PolicyInput(obs=_obs(world), detected=False, registered=False, estimate=None)) for _ in range(300)]
    assert Action.FORWARD not in facing and set(facing) == {Action.TURN_LEFT, Action.TURN_RIGHT}
    rw.reset(_ctx(world, seed=1))
    free = [rw.act(PolicyInput(obs=_obs(world), detected=False, registered=False, estimate=None)) for _ in range(300)]
    # forward with chance 1/3: 300 draws give 100 +- 8.2; 4.5 sigma either side
    assert abs(free.count(Action.FORWARD) - 100) < 4.5 * math.sqrt(300 * (1 / 3) * (2 / 3))
    rw.reset(_ctx(world, seed=1))
    bumped = [
        rw.act(PolicyInput(obs=_obs(world, collided=True), detected=False, registered=False, estimate=None))
        for _ in range(50)
    ]
    assert Action.FORWARD not in bumped  # the last forward step was refused: turn away


def test_an_unknown_policy_is_an_error_that_lists_the_built_ones():
    with pytest.raises(ConfigError, match="rw.*to"):
        make_policy("paparazo")
