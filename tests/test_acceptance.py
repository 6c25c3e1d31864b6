"""The registration's acceptance test on exact renders of an irregular prism: a view of mostly
new surface is accepted from the true pose and merged whole, a wrong-axis pose is refused, a
result far from a trailing prediction is merged, a turn faster than a body turns is not."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from pz.config import merged
from pz.geometry import pose_error
from pz.mapper import MapperConfig, ObjectMapper
from pz.registration import Registrar, RegistrationConfig

# a convex prism with no symmetry (a regular one would let ICP turn a view by a side onto
# itself), standing on the floor at the world's origin: its sides' directions and distances
SIDES_DEG = np.radians([0.0, 35.0, 80.0, 120.0, 160.0, 200.0, 245.0, 290.0, 325.0])
SIDES_M = np.array([0.30, 0.27, 0.32, 0.26, 0.29, 0.31, 0.27, 0.30, 0.28])
HEIGHT = 0.4
SIZE, FOCAL = 256, 220.0
K = np.array([[FOCAL, 0, SIZE / 2], [0, FOCAL, SIZE / 2], [0, 0, 1.0]])
NORMALS = np.vstack([np.stack([np.cos(SIDES_DEG), np.sin(SIDES_DEG), 0 * SIDES_DEG], 1), [[0, 0, 1.0], [0, 0, -1.0]]])
OFFSETS = np.concatenate([SIDES_M, [HEIGHT, 0.0]])
CENTRE = np.array([0.0, 0.0, HEIGHT / 2])


def _look_at(eye, target):
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)  # OpenCV axes: x right, y down, z forward
    T[:3, 3] = eye
    return T


def _view(azimuth_deg: float, distance: float = 1.5, height: float = 0.6):
    """(rgb, depth, mask, T_world_cam, world points) of the prism seen from ``azimuth_deg``, ray cast
    exactly (the intersection of its half-spaces), with a smooth colour pattern on its surface."""
    a = np.radians(azimuth_deg)
    eye = CENTRE + [distance * np.cos(a), distance * np.sin(a), height - HEIGHT / 2]
    T = _look_at(eye, CENTRE)
    v, u = np.mgrid[0:SIZE, 0:SIZE]
    d = np.stack([(u - K[0, 2]) / FOCAL, (v - K[1, 2]) / FOCAL, np.ones((SIZE, SIZE))], -1) @ T[:3, :3].T
    dn, room = d @ NORMALS.T, OFFSETS - NORMALS @ eye
    with np.errstate(divide="ignore", invalid="ignore"):
        t = room / dn
    near, far = np.where(dn < 0, t, -np.inf).max(-1), np.where(dn > 0, t, np.inf).min(-1)
    mask = (near <= far) & (near > 0)
    depth = np.where(mask, near, 0.0).astype(np.float32)  # d has unit z in the camera: t is the depth
    p = eye + depth[..., None] * d
    shade = 0.5 + 0.4 * np.sin(17 * p[..., 0] + 11 * p[..., 1] + 13 * p[..., 2])
    rgb = (255 * mask[..., None] * shade[..., None] * [1.0, 0.8, 0.6]).astype(np.uint8)
    return rgb, depth, mask, T, p[mask]


FIRST, NEW, NEAR = _view(0.0), _view(90.0), _view(30.0)


def _started(cfg: MapperConfig = MapperConfig(gaussian_model=False)) -> ObjectMapper:
    m = ObjectMapper(cfg)
    rgb, depth, mask, T, _ = FIRST
    assert m.step(0, rgb, depth, mask, K, T).initialised
    return m


def _unseen(points_world: np.ndarray, m: ObjectMapper) -> float:
    """Share of ``points_world`` farther than 1 cm from P (placed by O's true pose, O is static)."""
    d, _ = cKDTree(m.points_world(m.T_world_origin)).query(points_world)
    return float(np.mean(d > 0.01))


def test_a_view_of_mostly_unseen_surface_is_accepted_from_the_true_pose_and_merged_whole():
    m = _started()
    rgb, depth, mask, T, world = NEW
    unseen = _unseen(world, m)
    assert 0.65 <= unseen <= 0.8  # the set-up: about 70 % of this view is surface P has not seen
    s = m.step(1, rgb, depth, mask, K, T, T_world_obj_pred=m.T_world_origin)
    assert s.T_world_obj is not None, s.registration.reason
    d = s.registration.decision
    assert d.overlap < 0.5 and d.fitness >= 0.8  # judged on the old part only, where it fits
    rot, trans = pose_error(s.T_world_obj, m.T_world_origin)
    assert rot <= 0.5 and trans <= 5.0
    assert s.new_voxels > 0 and _unseen(world, m) <= 0.05  # the new surface is in P now (but the mask's eroded rim)


def _turned(T_world_obj: np.ndarray, centre_obj: np.ndarray, axis: int, deg: float) -> np.ndarray:
    """The object pose turned by ``deg`` about O's ``axis`` through ``centre_obj``."""
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    i, j = [k for k in range(3) if k != axis]
    D = np.eye(4)
    D[i, i], D[i, j], D[j, i], D[j, j] = c, -s, s, c
    D[:3, 3] = centre_obj - D[:3, :3] @ centre_obj
    return T_world_obj @ D


def test_the_view_turned_90_degrees_about_a_horizontal_axis_is_refused():
    m = _started()
    reg = Registrar(m.cfg.registration)
    reg.set_target(m.cloud.points, m.cloud.colors)
    rgb, depth, mask, T, _ = NEW
    from pz.perception import detect

    det = detect(rgb, depth, mask, K)
    frame = reg.frame(det.points_cam, det.colors)
    centre = m.cloud.points.mean(0)
    assert reg.judge(frame, np.linalg.inv(m.T_world_origin) @ T).ok  # from the true pose: accepted
    for axis in (0, 1):  # O's x and y axes are horizontal
        wrong = _turned(m.T_world_origin, centre, axis, 90.0)
        d = reg.judge(frame, np.linalg.inv(wrong) @ T)
        assert not d.ok and d.refusal in ("overlap", "fitness"), d
        bounds = m.cfg.registration.accept.ordinary
        assert d.overlap < bounds.overlap or d.fitness < bounds.fitness
        # registered from that pose as a guess (no prediction to gate it), no wrong-axis pose comes back
        r = reg.register(frame, T_obj_cam_guess=np.linalg.inv(wrong) @ T)
        assert not r.ok or pose_error(T @ np.linalg.inv(r.T_obj_cam), m.T_world_origin)[0] < 2.0


def _shifted(T_world_obj: np.ndarray, dx: float) -> np.ndarray:
    D = np.eye(4)
    D[0, 3] = dx
    return T_world_obj @ D


def test_a_result_ten_sigma_from_a_trailing_prediction_is_merged():
    """No gate on the prediction: the paper's motion model trails every bounce, so a result far from
    it in sigmas is no evidence against the result (docs/registration.md#acceptance)."""
    m = _started()
    rgb, depth, mask, T, _ = NEAR
    s = m.step(1, rgb, depth, mask, K, T, T_world_obj_pred=_shifted(m.T_world_origin, 0.03))
    assert s.T_world_obj is not None


def _expected_overlap_slow(points_cam, T_obj_cam, target_points, cell_m, margin):
    """The expected overlap point by point: P's nearest depth per image cell in a dict."""
    Ti = np.linalg.inv(T_obj_cam)
    cell = cell_m / float(np.median(points_cam[:, 2]))
    nearest = {}
    for p in target_points:
        q = Ti[:3, :3] @ p + Ti[:3, 3]
        if q[2] > 1e-3:
            key = (int(np.floor(q[0] / q[2] / cell)), int(np.floor(q[1] / q[2] / cell)))
            nearest[key] = min(nearest.get(key, np.inf), q[2])
    out = []
    for x in points_cam:
        key = (int(np.floor(x[0] / x[2] / cell)), int(np.floor(x[1] / x[2] / cell)))
        out.append(key in nearest and x[2] >= nearest[key] - margin)
    return np.array(out)


@pytest.mark.parametrize("dense", [True, False], ids=["dense grid", "occupied cells only"])
def test_the_expected_overlap_equals_its_point_by_point_twin(monkeypatch, dense):
    from pz.registration import accept

    if not dense:
        monkeypatch.setattr(accept, "_DENSE_CELLS", 0)
    rng = np.random.default_rng(3)
    for trial in range(4):
        P = rng.normal(size=(3000, 3)) * 0.15
        frame = rng.normal(size=(1500, 3)) * [0.12, 0.12, 0.05] + [0.03 * trial, 0.0, 1.8]
        T = np.eye(4)
        T[:3, :3] = _rot_z(0.3 * trial)
        T[:3, 3] = [0.0, 0.0, -1.8 + 0.1 * trial]
        cell, margin = 0.01 + 0.005 * trial, 0.004 * trial
        fast = accept.expected_overlap(frame, T, P, cell, margin)
        slow = _expected_overlap_slow(frame, T, P, cell, margin)
        assert 0 < fast.sum() < len(frame) and np.array_equal(fast, slow)


def test_the_per_cell_minimum_equals_numpys_unbuffered_minimum():
    from pz.registration.accept import cell_minimum

    rng = np.random.default_rng(5)
    for n, k in ((1, 5), (50, 0), (50, 3), (2000, 40000)):
        keys = rng.integers(0, n, size=k)
        values = rng.normal(size=k)
        values[::7] = values[:1].sum()  # ties inside a cell (no values: nothing)
        want = np.full(n, np.inf)
        np.minimum.at(want, keys, values)
        assert np.array_equal(cell_minimum(n, keys, values), want)


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_a_result_that_turns_the_object_faster_than_the_bound_is_not_merged():
    """The prism seen from 55 deg while the camera says 30: the frame implies that the object turned
    25 deg about its vertical axis since the first frame. With a bound of 15 deg a step that is
    refused one step later and merged two steps later; without the bound (0), merged at once."""
    rgb, depth, mask, T55, _ = _view(55.0)
    T30 = NEAR[3]
    assert RegistrationConfig().accept.turn_bound_deg == 15.0
    m = _started()
    pred = T30 @ np.linalg.inv(T55) @ m.T_world_origin  # the turned object, exactly: ICP starts at the answer
    before = len(m.cloud)
    s = m.step(1, rgb, depth, mask, K, T30, T_world_obj_pred=pred)
    d = s.registration.decision
    assert s.T_world_obj is None and len(m.cloud) == before and d.refusal == "turn" and "turned 25.0 deg" in d.detail
    m = _started()
    s = m.step(2, rgb, depth, mask, K, T30, T_world_obj_pred=pred)
    assert s.T_world_obj is not None and len(m.cloud) > before
    assert pose_error(s.T_world_obj, pred)[0] < 1.0
    off = merged(RegistrationConfig(), {"accept": {"turn_bound_deg": 0.0}})
    m = _started(MapperConfig(gaussian_model=False, registration=off))
    s = m.step(1, rgb, depth, mask, K, T30, T_world_obj_pred=pred)
    assert s.T_world_obj is not None


def test_a_lost_frame_probe_registers_as_the_lost_track_would_and_leaves_the_mapper_unchanged():
    """``probe_lost`` runs the lost track's recovery on a fork of the registrar: the near view is
    found from a guess 5 deg off, and the mapper's next real step is the same as without the probe."""
    def second_step(probe: bool):
        m = _started()
        rgb, depth, mask, T, _ = NEAR
        if probe:
            guess = m.T_world_origin.copy()
            guess[:3, :3] = guess[:3, :3] @ np.array([[np.cos(0.087), -np.sin(0.087), 0],
                                                       [np.sin(0.087), np.cos(0.087), 0], [0, 0, 1.0]])
            reg = m.probe_lost(depth, rgb, mask, K, T, guess, m.T_world_origin, 10)
            assert reg.ok, reg.reason
            deg, mm = pose_error(np.linalg.inv(reg.T_obj_cam), np.linalg.inv(T) @ m.T_world_origin)
            assert deg < 1.0 and mm < 5.0
            assert len(m.cloud) == size and m.last_measurement[0] == 0  # nothing merged, nothing measured
        s = m.step(1, rgb, depth, mask, K, T, T_world_obj_pred=m.T_world_origin)
        return s.T_world_obj, s.registration.decision.rmse, len(m.cloud)

    size = len(_started().cloud)
    a, b = second_step(False), second_step(True)
    assert np.array_equal(a[0], b[0]) and a[1] == b[1] and a[2] == b[2]
