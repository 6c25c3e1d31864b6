"""Registration and the mapper on simulator frames: accuracy, refusals that leave P untouched,
determinism, and the configuration's named choices."""


import numpy as np
import pytest

from bench.sequences import follow_action
from pz.config import ConfigError, merged
from pz.geometry import planar_pose, pose_error
from pz.mapper import MapperConfig, ObjectMapper
from pz.pipeline import Pipeline, PipelineConfig
from pz.registration import Registrar, RegistrationConfig, Track
from pz.sim import CameraConfig, MotionConfig, SimConfig, World
from tests.conftest import floor_scene

SIZE = 192


def _sequence(obj: str, steps: int, seed: int = 3, size: int = SIZE):
    w = World(SimConfig(object=obj, motion=MotionConfig(kind="bb"), camera=CameraConfig(width=size, height=size)),
              scene=floor_scene())
    obs = w.reset(seed)
    out = []
    for _ in range(steps):
        out.append((obs, w.T_world_obj))
        obs = w.step(follow_action(w))
    return out


@pytest.fixture(scope="module")
def crate_frames():
    return _sequence("crate", 14)


def _run(frames, cfg=MapperConfig(gaussian_model=False)):
    """The mapper with the EKF's prediction as each frame's initial guess, as in an episode."""
    pipe = Pipeline(PipelineConfig(mapper=cfg))
    return pipe.mapper, [pipe.step(obs).frame for obs, _ in frames]


def test_registration_follows_the_true_motion(crate_frames):
    m, steps = _run(crate_frames)
    assert steps[0].initialised
    X = np.linalg.inv(crate_frames[0][1]) @ m.T_world_origin  # true object frame -> O, fixed
    errs = [pose_error(s.T_world_obj, T_true @ X) for s, (_, T_true) in zip(steps[1:], crate_frames[1:])]
    assert all(s.T_world_obj is not None for s in steps[1:])
    rot, trans = np.array(errs).T
    assert np.median(rot) <= 0.5 and np.median(trans) <= 5.0, errs
    assert rot.max() <= 1.0 and trans.max() <= 10.0, errs


def test_same_frames_give_bit_identical_measurements(crate_frames):
    _, a = _run(crate_frames[:6])
    _, b = _run(crate_frames[:6])
    for sa, sb in zip(a, b):
        assert np.array_equal(sa.T_world_obj, sb.T_world_obj)


def _state(m: ObjectMapper):
    return m.cloud.points.copy(), m.cloud.colors.copy(), len(m.keyframes), m.last_measurement


def test_another_object_in_its_place_gives_no_measurement_and_leaves_P_alone(crate_frames):
    m, _ = _run(crate_frames)
    before = _state(m)
    obs, _ = _sequence("jug", 1)[0]  # same seed: the jug stands where the crate started
    T_pred = m.last_measurement[1]
    s = m.step(99, obs.rgb, obs.depth, obs.mask, obs.K, obs.T_world_cam, T_world_obj_pred=T_pred)
    assert s.detected and s.T_world_obj is None
    assert not s.registration.ok and s.registration.reason
    after = _state(m)
    assert np.array_equal(before[0], after[0]) and np.array_equal(before[1], after[1])
    assert before[2:] == after[2:]


def test_mostly_occluded_or_nan_frames_give_no_measurement_and_leave_P_alone(crate_frames):
    m, _ = _run(crate_frames[:8])
    before = _state(m)
    obs, _ = crate_frames[8]
    rows = np.flatnonzero(obs.mask.any(1))
    occluded = obs.mask.copy()
    occluded[rows[: int(0.9 * len(rows))]] = False  # all but a sliver hidden
    nan_depth = np.full_like(obs.depth, np.nan)
    for mask, depth in ((occluded, obs.depth), (obs.mask, nan_depth), (np.zeros_like(obs.mask), obs.depth)):
        s = m.step(obs.step, obs.rgb, depth, mask, obs.K, obs.T_world_cam)
        assert s.T_world_obj is None
    after = _state(m)
    assert np.array_equal(before[0], after[0]) and before[2:] == after[2:]


def test_fpfh_coarse_stage_registers_a_frame_without_a_guess(crate_frames):
    m, steps = _run(crate_frames[:8])
    obs, _ = crate_frames[8]
    tracked = m.step(obs.step, obs.rgb, obs.depth, obs.mask, obs.K, obs.T_world_cam).registration.T_obj_cam
    from pz.perception import detect

    det = detect(obs.rgb, obs.depth, obs.mask, obs.K)
    reg = Registrar(merged(RegistrationConfig(), {"coarse": {"method": "fpfh"}}))
    reg.set_target(m.cloud.points, m.cloud.colors)
    r = reg.register(det.points_cam, det.colors, None)
    assert r.ok and r.used_coarse
    rot, trans = pose_error(r.T_obj_cam, tracked)
    assert rot <= 1.0 and trans <= 10.0


def test_kiss_matchers_coarse_stage_computes_no_fpfh_and_matches_clouds_that_have_them(monkeypatch):
    """KISS-Matcher reads the points only: its coarse stage skips Open3D's normals and FPFH
    features (RANSAC's), gives KISS-Matcher the same points as on clouds that have them computed,
    and finds the pose. The armchair's surface against itself moved, where the match is found
    (hundreds of inliers)."""
    from pz.registration import clouds, coarse
    from pz.registration.records import RegistrationTimes
    from pz.sim.objects import builtin_object

    obj = builtin_object("armchair", 20000)
    T = planar_pose(0.1, -0.05, 0.4, z=1.5)
    cam = (obj.gt_points - T[:3, 3]) @ T[:3, :3]  # the surface seen from camera pose T in O
    cfg = RegistrationConfig()
    assert cfg.coarse.method == "kiss_matcher"

    def pyramids(features: bool):
        src = clouds.Pyramid(cam, obj.gt_colors, cfg, normals=False)
        tgt = clouds.Pyramid(obj.gt_points, obj.gt_colors, cfg, normals=True)
        if features:  # the clouds as the coarse stage left them before: normals and FPFH computed
            voxel = max(cfg.coarse.voxel, src.spacing, tgt.spacing)
            src.coarse(voxel, True), tgt.coarse(voxel, True)
        return src, tgt

    import kiss_matcher

    seen = []
    real = kiss_matcher.KISSMatcher

    class Recorded:  # KISS-Matcher as it is, recording the points it is given
        def __init__(self, kcfg):
            self.km = real(kcfg)

        def estimate(self, s, t):
            seen.append((np.array(s), np.array(t)))
            return self.km.estimate(s, t)

        def get_num_final_inliers(self):
            return self.km.get_num_final_inliers()

    monkeypatch.setattr(kiss_matcher, "KISSMatcher", Recorded)
    src, tgt = pyramids(True)
    with_features = coarse.coarse(src, tgt, src.spacing, cfg, lambda: 0, RegistrationTimes())
    calls = []
    monkeypatch.setattr(clouds.o3d().pipelines.registration, "compute_fpfh_feature",
                        lambda *a, **k: calls.append(1))
    src, tgt = pyramids(False)
    without = coarse.coarse(src, tgt, src.spacing, cfg, lambda: 0, RegistrationTimes())
    # KISS-Matcher on several threads may answer the same points slightly differently from one
    # call to the next, so the two calls are compared by what they were given
    assert not calls and len(seen) == 2
    assert all(np.array_equal(x, y) for x, y in zip(seen[0], seen[1]))
    for T_c, _, ok in (with_features, without):
        assert ok and np.abs(T_c - T).max() < 0.02


def _yaw_shift(T: np.ndarray, yaw_deg: float, shift) -> np.ndarray:
    """``T`` (an object pose) turned about its own vertical and moved along the floor."""
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    D = np.eye(4)
    D[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    D[:3, 3] = shift
    return T @ D


def test_a_prediction_that_ran_off_is_recovered_by_the_search(crate_frames):
    """A guess 39 cm and 20 degrees off, beyond ICP's reach: with the search the frame registers
    as it does from a good guess; without it (ICP and the coarse stage alone) there is no measurement."""
    from pz.perception import detect

    m, _ = _run(crate_frames[:10])
    obs, _ = crate_frames[10]
    det = detect(obs.rgb, obs.depth, obs.mask, obs.K)
    right = m.step(obs.step, obs.rgb, obs.depth, obs.mask, obs.K, obs.T_world_cam).registration.T_obj_cam
    T_world_obj = obs.T_world_cam @ np.linalg.inv(right)
    far = np.linalg.inv(_yaw_shift(T_world_obj, 20.0, (0.3, -0.25, 0.0))) @ obs.T_world_cam
    found = {}
    for search in (True, False):
        reg = Registrar(merged(m.cfg.registration, {"search": {"enabled": search}}))
        reg.set_target(m.cloud.points, m.cloud.colors)
        found[search] = reg.register(det.points_cam, det.colors, far)
    r = found[True]
    assert r.ok and r.used_coarse, r.reason
    rot, trans = pose_error(r.T_obj_cam, right)
    assert rot <= 0.5 and trans <= 5.0
    assert not found[False].ok  # without the search this guess is out of reach (so the search did it)


def test_a_pose_found_without_the_guess_must_pass_the_strict_test(crate_frames):
    """The same frame and coarse stage as above: a strict test no alignment can pass refuses what
    the coarse stage found, while a guessed pose is still judged by the ordinary test."""
    from pz.perception import detect

    m, _ = _run(crate_frames[:8])
    obs, _ = crate_frames[8]
    det = detect(obs.rgb, obs.depth, obs.mask, obs.K)
    tracked = m.step(obs.step, obs.rgb, obs.depth, obs.mask, obs.K, obs.T_world_cam).registration.T_obj_cam
    reg = Registrar(merged(RegistrationConfig(), {"coarse": {"method": "fpfh"}, "accept": {"strict": {"rmse": 1e-9}}}))
    reg.set_target(m.cloud.points, m.cloud.colors)
    r = reg.register(det.points_cam, det.colors, None)
    assert not r.ok and r.decision.refusal == "rmse" and r.decision.strict, r.reason
    assert reg.register(det.points_cam, det.colors, tracked).ok


def test_colored_icp_refinement_follows_the_true_motion(crate_frames):
    """The paper's refinement, robustified by the Tukey kernel, tracks as point-to-plane does."""
    colored = merged(RegistrationConfig(), {"refine": {"method": "colored_icp", "colored_stages": 3}})
    cfg = MapperConfig(registration=colored, gaussian_model=False)
    m, steps = _run(crate_frames, cfg)
    X = np.linalg.inv(crate_frames[0][1]) @ m.T_world_origin
    assert all(s.T_world_obj is not None for s in steps[1:]), [s.registration.reason for s in steps[1:]]
    rot, trans = np.array(
        [pose_error(s.T_world_obj, T_true @ X) for s, (_, T_true) in zip(steps[1:], crate_frames[1:])]
    ).T
    assert np.median(rot) <= 0.5 and np.median(trans) <= 5.0


def test_colored_icp_on_the_cropped_target_gives_the_whole_targets_pose(crate_frames):
    """The crop (P's points near the frame only) is a speed-up: the same frame from the same
    guess lands where it lands against the whole of P."""
    from pz.perception import detect

    m, _ = _run(crate_frames[:8])
    obs, _ = crate_frames[8]
    det = detect(obs.rgb, obs.depth, obs.mask, obs.K)
    guess = np.linalg.inv(m.last_measurement[1]) @ obs.T_world_cam
    poses = []
    for crop in (True, False):
        reg = Registrar(merged(RegistrationConfig(), {"refine": {"method": "colored_icp", "colored_stages": 3,
                                                                  "colored_crop": crop}}))
        reg.set_target(m.cloud.points, m.cloud.colors)
        r = reg.register(det.points_cam, det.colors, guess)
        assert r.ok, r.reason
        poses.append(r.T_obj_cam)
    rot, trans = pose_error(*poses)
    assert rot <= 0.01 and trans <= 0.05


def test_the_combined_refinement_is_point_to_plane_unless_a_direction_is_weak(crate_frames):
    """point_to_plane+colored_icp gives point-to-plane's pose, bit for bit, when no frame counts
    as weakly pinned (colored_below 0), and Colored ICP's when every frame does."""
    from pz.perception import detect

    m, _ = _run(crate_frames[:8])
    obs, _ = crate_frames[8]
    det = detect(obs.rgb, obs.depth, obs.mask, obs.K)
    guess = np.linalg.inv(m.last_measurement[1]) @ obs.T_world_cam

    def pose(**kw):
        reg = Registrar(merged(RegistrationConfig(), {"refine": kw}))
        reg.set_target(m.cloud.points, m.cloud.colors)
        r = reg.register(det.points_cam, det.colors, guess)
        assert r.ok, r.reason
        return r.T_obj_cam

    plane, colored = pose(method="point_to_plane"), pose(method="colored_icp")
    assert not np.array_equal(plane, colored)
    assert np.array_equal(pose(method="point_to_plane+colored_icp", colored_below=0.0), plane)
    assert np.array_equal(pose(method="point_to_plane+colored_icp", colored_below=1e9), colored)


def test_every_source_and_track_state_meets_the_tests_of_its_row_in_the_table(crate_frames):
    """``accept.TESTS`` decides each pose's tests from where it came from and the track's state.
    The frame at its registered pose, judged with a strict RMSE bound no alignment meets and a last
    measurement 40 deg away: a row with the ordinary bounds passes the fit's tests and is refused
    by the turn bound; a row with the strict bounds is refused for its RMSE and marked strict; with
    the turn bound off the ordinary rows accept it. Rows decided elsewhere (hypotheses, oracle) and
    pairs the table does not hold are refused outright rather than judged by the wrong tests. With
    both degeneracy tests beyond reach, a row that makes the slide test refuses it as ``slides``,
    one that bounds the weakest direction as ``degenerate``."""
    from pz.perception import detect
    from pz.registration import TRACK_STATES
    from pz.registration.accept import SOURCES, TESTS, tests_for

    m, _ = _run(crate_frames[:8])
    obs, _ = crate_frames[8]
    det = detect(obs.rgb, obs.depth, obs.mask, obs.K)
    right = m.registrar.register(det.points_cam, det.colors, np.linalg.inv(m.last_measurement[1]) @ obs.T_world_cam)
    assert right.ok and right.rmse > 0
    still = np.linalg.inv(_yaw_shift(obs.T_world_cam @ np.linalg.inv(right.T_obj_cam), 40.0, (0, 0, 0))) \
        @ obs.T_world_cam
    judges = {b: Registrar(merged(m.cfg.registration, {"accept": {"strict": {"rmse": 1e-9}, "turn_bound_deg": b}}))
              for b in (15.0, 0.0)}
    # the degeneracy tests beyond any frame's, the ordinary bounds otherwise met: each row's own refuses
    pinning = Registrar(merged(m.cfg.registration, {"accept": {"strict": {"rmse": 1.0, "fitness": 0.01, "overlap": 0.0},
                                                               "constraint": 1e9, "pinned_z": 1e9}}))
    for r in (*judges.values(), pinning):
        r.set_target(m.cloud.points, m.cloud.colors)
    frame = m.registrar.frame(det.points_cam, det.colors)
    seen = set()
    for source in SOURCES:
        for state in TRACK_STATES:
            track = Track(state=state, T_obj_cam_still=still, steps_since=1)
            row = TESTS.get((source, state))
            if row is None or not row.bounds:
                with pytest.raises(ValueError):
                    judges[15.0].judge(frame, right.T_obj_cam, source=source, track=track)
                if row is None:
                    with pytest.raises(ValueError, match="no pose comes from"):
                        tests_for(source, state)
                continue
            seen.add((source, state))
            pin = pinning.judge(frame, right.T_obj_cam, source=source, track=track)
            assert pin.refusal == ("slides" if "slide" in row.checks else "degenerate"), (source, state, pin.detail)
            d = judges[15.0].judge(frame, right.T_obj_cam, source=source, track=track)
            off = judges[0.0].judge(frame, right.T_obj_cam, source=source, track=track)
            assert d.strict == (row.bounds == "strict") == off.strict, (source, state)
            if row.bounds == "strict":
                assert not d.ok and d.refusal == "rmse" and off.refusal == "rmse", (source, state, d.detail)
            else:
                assert "turn" in row.checks and not d.ok and d.refusal == "turn", (source, state, d.detail)
                assert off.ok, (source, state, off.detail)
    assert seen == {k for k, t in TESTS.items() if t.bounds}


def test_a_result_that_fits_much_worse_than_the_recent_ones_is_rechecked_and_kept_unless_the_track_is_lost(
        crate_frames):
    """Frame points jittered by 3 mm fit P with an RMSE well above twice that of the frames before
    (about 1 mm at this small size): with a recheck at twice the recent median the search looks
    for a better pose and finds none (every pose fits a jittered frame as badly), and the result
    from the guess stands; but for a lost track it is judged by the strict test, whose RMSE bound
    (2 mm) it fails, so it is refused. The clean frame is not rechecked."""
    from pz.perception import detect

    recheck = merged(RegistrationConfig(), {"accept": {"recheck_gain": 2.0}})
    cfg = MapperConfig(registration=recheck, gaussian_model=False)
    m, _ = _run(crate_frames[:8], cfg)
    obs, _ = crate_frames[8]
    det = detect(obs.rgb, obs.depth, obs.mask, obs.K)
    guess = np.linalg.inv(m.last_measurement[1]) @ obs.T_world_cam
    noisy = det.points_cam + np.random.default_rng(0).normal(0.0, 0.003, det.points_cam.shape)
    bound = m.registrar.recheck_rmse
    assert bound < m.cfg.registration.accept.ordinary.rmse
    m.registrar.set_target(m.cloud.points, m.cloud.colors)  # both against the same P (the history stays)
    off = Registrar(merged(m.cfg.registration, {"accept": {"recheck_gain": 0.0}}))
    off.set_target(m.cloud.points, m.cloud.colors)
    plain = off.register(noisy, det.colors, guess)
    assert plain.ok and not plain.rechecked and plain.rmse > bound
    assert plain.rmse > m.cfg.registration.accept.strict.rmse
    r = m.registrar.register(noisy, det.colors, guess)
    assert r.ok and r.rechecked and not r.used_coarse and r.times.coarse_ms > 0  # the search ran, found nothing better
    assert np.array_equal(r.T_obj_cam, plain.T_obj_cam)
    from pz.registration.accept import TESTS

    for state in ("contradicted", "lost"):  # the rows of the table that hold the suspect check
        assert "suspect" in TESTS["guess", state].checks
        r = m.registrar.register(noisy, det.colors, guess, track=Track(state=state))
        assert not r.ok and r.decision.strict and r.decision.refusal == "rmse" and r.decision.source == "guess"
        assert r.rmse == plain.rmse  # the guess's result, refused
    assert "suspect" not in TESTS["guess", "tracking"].checks
    assert m.registrar.register(noisy, det.colors, guess, track=Track(state="tracking")).ok
    clean = m.registrar.register(det.points_cam, det.colors, guess)
    assert clean.ok and not clean.rechecked


@pytest.mark.parametrize("group,field,value", [("refine", "colored_lambda", 0.0), ("refine", "colored_stages", -1),
                                               ("refine", "colored_below", -1.0), ("accept", "recheck_gain", -1.0),
                                               ("accept", "recheck_window", -1)])
def test_out_of_range_registration_settings_are_config_errors(group, field, value):
    with pytest.raises(ConfigError, match=field):
        merged(RegistrationConfig(), {group: {field: value}})


@pytest.mark.parametrize("where,value", [("ordinary", {"fitness": 0.0}), ("strict", {"overlap": 1.5}),
                                         ("ordinary", {"rmse": -1.0})])
def test_out_of_range_bounds_are_config_errors_naming_the_bounds(where, value):
    with pytest.raises(ConfigError, match=f"accept.{where}"):
        merged(RegistrationConfig(), {"accept": {where: value}})


@pytest.mark.parametrize("group,field,value", [("coarse", "method", "teaser"), ("refine", "method", "gicp"),
                                               ("coarse", "when", "sometimes")])
def test_unknown_registration_names_list_the_valid_ones(group, field, value):
    with pytest.raises(ConfigError, match="valid"):
        merged(RegistrationConfig(), {group: {field: value}})


_SPARSE_TARGET = """
import numpy as np
from pz.registration import Registrar, RegistrationConfig
g = np.arange(-0.2, 0.2 + 1e-9, 0.05)
u, v = (a.ravel() for a in np.meshgrid(g, g))
h = np.full_like(u, 0.2)
box = np.unique(np.round(np.concatenate([np.stack(p, 1) for p in (
    (u, v, h), (u, v, -h), (u, h, v), (u, -h, v), (h, u, v), (-h, u, v))]), 6), axis=0)
reg = Registrar(RegistrationConfig())
reg.set_target(box, np.full(box.shape, 0.5))
f = np.arange(-0.2, 0.2 + 1e-9, 0.02)
fu, fv = (a.ravel() for a in np.meshgrid(f, f))
face = np.stack([fu, fv, np.full_like(fu, 1.0)], 1)  # one face, densely sampled, 0.8 m ahead
out = reg.register(face, np.full(face.shape, 0.5), None)
print("finished", out.ok)
"""


def test_the_coarse_stage_survives_a_target_sparser_than_its_voxel():
    # a 5 cm sampled box seen as a 2 cm sampled face: at the frame's 2 cm voxel KISS-Matcher's normal radius finds no
    # neighbours and it dies with SIGSEGV; the stage must coarsen its voxel to the sampling
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-c", _SPARSE_TARGET], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "finished" in r.stdout, (r.returncode, r.stderr[-500:])


def test_reacquisition_recovers_the_pose_from_a_stale_prediction(crate_frames):
    """The object seen again after a gap while the estimator coasted 1 m and 45 deg off: the
    retries (the guess moved onto the detection, then no guess) give the right pose, and the
    mapper takes that route only once more than guess_max_age steps passed without a measurement."""
    from pz.perception import detect

    obs, _ = crate_frames[13]
    m, _ = _run(crate_frames[:10])
    right = m.step(obs.step, obs.rgb, obs.depth, obs.mask, obs.K, obs.T_world_cam).registration.T_obj_cam
    stale = _yaw_shift(obs.T_world_cam @ np.linalg.inv(right), 45.0, (0.8, -0.6, 0.0))
    m, _ = _run(crate_frames[:10])
    det = detect(obs.rgb, obs.depth, obs.mask, obs.K, m.cfg.perception)
    reg = m._reacquire(m.registrar, m.registrar.frame(det.points_cam, det.colors), det, obs.T_world_cam, stale, None)
    assert reg is not None and reg.ok, getattr(reg, "reason", None)
    rot, trans = pose_error(reg.T_obj_cam, right)
    assert rot <= 1.0 and trans <= 10.0
    last = m.last_measurement[0]
    assert m.track_state(last + m.cfg.guess_max_age) == "tracking"
    assert m.track_state(last + m.cfg.guess_max_age + 1) == "lost"


def test_a_lost_track_is_registered_on_every_kth_frame_that_sees_the_object(crate_frames):
    """Once the track is lost, ``recover_every = 3`` registers the first frame that sees the
    object and every third after it (each with the whole recovery) and leaves the others
    untried; 1 tries every frame. A frame of another object never registers against the crate's P."""
    jug = _sequence("jug", 7)

    def tried(every):
        m, _ = _run(crate_frames[:6], MapperConfig(gaussian_model=False, recover_every=every))
        calls = []
        register = m.registrar.register
        m.registrar.register = lambda *a, **k: calls.append(1) or register(*a, **k)
        lost_from = m.last_measurement[0] + m.cfg.guess_max_age + 1
        out = []
        for i, (obs, _) in enumerate(jug):
            n = len(calls)
            s = m.step(lost_from + i, obs.rgb, obs.depth, obs.mask, obs.K, obs.T_world_cam, m.last_measurement[1])
            assert s.detected and s.T_world_obj is None
            assert (s.registration is None) == (len(calls) == n)
            out.append(len(calls) > n)
        return out

    assert tried(3) == [True, False, False, True, False, False, True]
    assert tried(1) == [True] * 7
    with pytest.raises(ConfigError, match="recover_every"):
        MapperConfig(recover_every=0)


def test_a_frame_registered_from_several_guesses_gives_what_fresh_registrations_give(crate_frames):
    """The mapper's reacquisition registers one frame from up to three guesses, sharing its
    down-sampled levels and its coarse result: each outcome is that of a fresh registration.

    KISS-Matcher on several threads (TBB, OpenMP) can count a failing match's few inliers
    differently from one call to the next (0 or 2 instead of 3 in 4 of 120 calls on this
    frame; never on one CPU; docs/results/2026-12-17-kiss-matcher-threads.md): where both calls
    fall short of ``coarse.min_inliers``, only the outcome is compared, not that count."""
    from pz.perception import detect

    m, _ = _run(crate_frames[:10])
    obs, _ = crate_frames[10]
    det = detect(obs.rgb, obs.depth, obs.mask, obs.K)
    right = m.step(obs.step, obs.rgb, obs.depth, obs.mask, obs.K, obs.T_world_cam).registration.T_obj_cam
    T_world_obj = obs.T_world_cam @ np.linalg.inv(right)
    guesses = [right, np.linalg.inv(_yaw_shift(T_world_obj, 20.0, (0.3, -0.25, 0.0))) @ obs.T_world_cam, None]
    shared = Registrar(m.cfg.registration)
    shared.set_target(m.cloud.points, m.cloud.colors)
    frame = shared.frame(det.points_cam, det.colors)
    for g in guesses:
        fresh = Registrar(m.cfg.registration)
        fresh.set_target(m.cloud.points, m.cloud.colors)
        a, b = shared.register(frame, T_obj_cam_guess=g), fresh.register(det.points_cam, det.colors, g)
        few = max(a.coarse_inliers, b.coarse_inliers) < m.cfg.registration.coarse.min_inliers
        if few and a.reason.startswith("coarse registration found too few inliers"):
            assert not a.ok and not a.used_coarse and b.reason.startswith("coarse registration found too few")
        elif few:  # the coarse match was not trusted either way: the outcome, not its inlier count
            assert (a.ok, a.reason, a.used_coarse) == (b.ok, b.reason, b.used_coarse)
        else:
            outcome = (a.ok, a.reason, a.used_coarse, a.coarse_inliers)
            assert outcome == (b.ok, b.reason, b.used_coarse, b.coarse_inliers)
        if a.ok:
            assert np.array_equal(a.T_obj_cam, b.T_obj_cam)


def test_the_cell_set_holds_the_cells_that_sorting_their_keys_finds():
    """CellSet (a dense grid) against the obvious twin: the points' voxel keys and their 26
    neighbours' keys, tested with np.isin."""
    from pz.cloud import CellSet, neighbour_offsets, voxel_keys

    rng = np.random.default_rng(4)
    pts = rng.normal(0.0, 0.2, (300, 3)) + (1.0, -2.0, 0.3)
    queries = rng.normal(0.0, 0.3, (5000, 3)) + (1.0, -2.0, 0.3)
    for cell in (0.03, 0.1):
        near = np.unique((np.unique(voxel_keys(pts, cell))[:, None] + neighbour_offsets()[None]).ravel())
        want = np.isin(voxel_keys(queries, cell), near)
        assert np.array_equal(CellSet(pts, cell).contains(queries), want) and 0 < want.mean() < 1
    assert not CellSet(np.zeros((0, 3)), 0.1).contains(queries).any()


def test_colored_icp_sees_exactly_the_points_of_p_within_reach_of_the_frame():
    from scipy.spatial.distance import cdist

    from pz.registration.clouds import cloud as _cloud
    from pz.registration.clouds import crop_near as _crop_near

    rng = np.random.default_rng(5)
    target = rng.uniform(-0.5, 0.5, (3000, 3))
    frame = rng.uniform(-0.2, 0.1, (200, 3))
    kept = np.asarray(_crop_near(_cloud(target), frame, 0.05).points)
    want = target[cdist(target, frame).min(1) <= 0.05]
    assert len(kept) == len(want) > 0 and np.array_equal(np.sort(kept, 0), np.sort(want, 0))


def test_a_pass_that_fits_worse_than_a_degenerate_run_from_the_same_start_is_refused():
    """The jug under CBB at step 41 (bench.perf registration): ICP on the overlap ended degenerate
    (weakest 0.0010) at fitness 0.998 and RMSE 0.35 mm, 0.03 deg from the truth; the run with a
    whole-frame first stage passed at fitness 0.96 and RMSE 0.83 mm, 33 deg about the jug's axis,
    held there by new surface lying on P's handle. The pass is refused as degenerate; a degenerate
    run that fits worse on either count, or a run refused for another reason, does not overrule it,
    nor does one whose fitness is within the margin (a sliver of a new face pinning a face-on box)."""
    from pz.registration.records import Decision
    from pz.registration.registrar import _Attempt, _undragged

    def attempt(ok, fitness, rmse, refusal=""):
        d = Decision(ok=ok, refusal=refusal, fitness=fitness, rmse=rmse, constraint=0.0054 if ok else 0.001)
        return _Attempt(decision=d, T=np.eye(4) if ok else None, fit=None)

    passed = attempt(True, 0.96, 8.3e-4)
    r = _undragged(passed, [attempt(False, 0.998, 3.5e-4, "degenerate"), passed], 0.01)
    assert not r.ok and r.T is None and r.decision.refusal == "degenerate" and "dragged" in r.decision.detail
    for other in (attempt(False, 0.998, 9.0e-4, "degenerate"), attempt(False, 0.95, 3.5e-4, "degenerate"),
                  attempt(False, 0.998, 3.5e-4, "turn"), attempt(True, 0.998, 3.5e-4)):
        assert _undragged(passed, [other, passed], 0.01) is passed
    refused = attempt(False, 0.9, 1e-3, "fitness")
    assert _undragged(refused, [attempt(False, 0.998, 3.5e-4, "degenerate")], 0.01) is refused
    # the crate face-on (TO, apartment, BB, step 24): a sliver of the next face pins the pass, at a
    # higher RMSE (1.88 against 0.69 mm) but with the overlap still matched (0.995 against 1.000)
    sliver = attempt(True, 0.995, 1.88e-3)
    assert _undragged(sliver, [attempt(False, 1.0, 6.9e-4, "degenerate"), sliver], 0.01) is sliver


def test_the_refusal_reported_is_the_refused_attempt_that_came_closest_never_one_that_passed():
    """TO on storage / jug / BB at the paper's episode: the search's passing attempts stayed among
    the tried ones when the strict test refused the best of them (a lost track's suspect fit), and
    picking the closest refusal failed on them."""
    from pz.registration.records import Decision
    from pz.registration.registrar import _closest

    passed = Decision(ok=True, refusal="", fitness=0.9, rmse=1e-3)
    strict = Decision(ok=False, refusal="rmse", fitness=0.95, rmse=2e-3, strict=True)
    early = Decision(ok=False, refusal="overlap", fitness=0.2, rmse=5e-3)
    assert _closest([early, passed, strict, passed]) is strict
    assert _closest([early, Decision(ok=False, refusal="overlap", fitness=0.3, rmse=4e-3)]) is early


def test_the_moved_guess_of_a_reacquisition_must_pass_the_strict_test(crate_frames):
    """With a strict RMSE bound no alignment can meet, the tracked pose still registers as a guess,
    but not as a lost track's moved guess (a start the caller made up), and the mapper's
    reacquisition, whose moved guess is made up and whose last resort is the coarse stage, finds
    nothing from a stale prediction (with the default strict bound it recovers that frame:
    ``test_reacquisition_recovers_the_pose_from_a_stale_prediction``)."""
    from pz.perception import detect

    cfg = MapperConfig(registration=merged(RegistrationConfig(), {"accept": {"strict": {"rmse": 1e-9}}}),
                       gaussian_model=False)
    obs, _ = crate_frames[10]  # the frame after the last one merged: the guess is as near as it gets
    m, _ = _run(crate_frames[:10], cfg)
    det = detect(obs.rgb, obs.depth, obs.mask, obs.K, m.cfg.perception)
    frame = m.registrar.frame(det.points_cam, det.colors)
    right = m.registrar.register(frame, T_obj_cam_guess=m.registrar.register(
        frame, T_obj_cam_guess=np.linalg.inv(m.last_measurement[1]) @ obs.T_world_cam).T_obj_cam)
    assert right.ok
    strict = m.registrar.register(frame, T_obj_cam_guess=right.T_obj_cam, source="moved", track=Track(state="lost"))
    assert not strict.ok and strict.decision.strict and strict.decision.refusal == "rmse"
    stale = _yaw_shift(obs.T_world_cam @ np.linalg.inv(right.T_obj_cam), 45.0, (0.8, -0.6, 0.0))
    failed = object()
    assert m._reacquire(m.registrar, frame, det, obs.T_world_cam, stale, failed) is failed


def _face_alignment(frame_side: float, seed: int = 0):
    """An alignment at the true pose of a frame that sees a square of side ``frame_side`` m in the
    middle of P's 0.3 m square face (a plane 1 m ahead of the camera, facing it)."""
    import open3d as o3d

    from pz.registration.clouds import cloud
    from pz.registration.refine import Alignment

    rng = np.random.default_rng(seed)
    P = np.c_[rng.uniform(-0.15, 0.15, (20000, 2)), np.ones(20000)]
    F = np.c_[rng.uniform(-frame_side / 2, frame_side / 2, (3000, 2)), np.ones(3000)]
    target, source = cloud(P), cloud(F)
    target.normals = o3d.utility.Vector3dVector(np.tile([0.0, 0.0, 1.0], (len(P), 1)))
    r = o3d.pipelines.registration.evaluate_registration(source, target, 0.01, np.eye(4))
    return Alignment(T=np.eye(4), source=source, target=target, corr=np.asarray(r.correspondence_set), distance=0.01)


@pytest.mark.parametrize("side,pinned", [(0.1, False), (0.3, True)])
def test_the_slide_test_refuses_a_view_inside_a_larger_face_and_passes_one_its_edges_pin(side, pinned):
    # a patch of a larger plane fits as well anywhere along it: no point changes its status, z = 0;
    # the whole face seen loses its edges' strip when slid or turned: McNemar's z far above 2.33
    from pz.registration import accept
    from pz.registration.refine import plane_fit

    a = _face_alignment(side)
    fit = plane_fit(a.source, a.target, a.T, a.corr)
    assert fit.weakest < 1e-6  # the eigenvalue test calls both degenerate
    z = accept.pinned(a, fit, 0.02)
    assert (z >= 2.33) == pinned, z
    from scipy.spatial import cKDTree  # the registrar's tree, built once per target, changes nothing

    assert accept.pinned(a, fit, 0.02, tree=cKDTree(np.asarray(a.target.points))) == z
    d, _ = accept.judge(a, RegistrationConfig(), np.asarray(a.target.points), 0.005, "coarse")
    assert d.strict and d.pinned == pytest.approx(z)  # P covers the whole frame: every point is judged
    assert (d.refusal != "slides") == pinned, d.detail


def test_a_slide_turns_about_the_correspondences_centroid_by_the_step_over_their_radius():
    # the twist plane_fit measures information in: its translation moves the centroid, its rotation
    # part (times the radius) turns about it, so a step of s moves the points by about s
    from scipy.spatial.transform import Rotation

    from pz.registration.refine import plane_fit, slid

    a = _face_alignment(0.3)
    fit = plane_fit(a.source, a.target, a.T, a.corr)
    for k in range(6):
        M = slid(fit, a.T, 0.02, k)
        rot, trans = fit.directions[:3, k], fit.directions[3:, k]
        assert M[:3, :3] @ fit.centre + M[:3, 3] - fit.centre == pytest.approx(0.02 * trans, abs=1e-12)
        assert Rotation.from_matrix(M[:3, :3]).as_rotvec() == pytest.approx(0.02 * rot / fit.radius, abs=1e-12)
