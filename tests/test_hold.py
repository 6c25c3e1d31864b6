"""Holding weak directions: along a turn a view cannot pin, a registration from the guess stays
where the guess had it; along the directions it pins it takes the fit's pose, and a weak slide
(a face-on plane) is not held."""

import numpy as np
from scipy.spatial.transform import Rotation

from pz.geometry import pose_error
from pz.registration import Registrar, RegistrationConfig, refine
from pz.registration.clouds import o3d

RADIUS, HEIGHT = 0.2, 0.4
HOLD = 0.01  # the level measured (docs/results/2026-12-18-hold.md); off by default


def _capped_cylinder(spacing: float = 0.004) -> tuple[np.ndarray, np.ndarray]:
    """Points [N, 3] and normals of a cylinder's side and top about O's z axis: it can turn about
    that axis without any point leaving its surface."""
    a = np.arange(0, 2 * np.pi, spacing / RADIUS)
    z = np.arange(0, HEIGHT, spacing)
    A, Z = np.meshgrid(a, z)
    side = np.stack([RADIUS * np.cos(A), RADIUS * np.sin(A), Z], -1).reshape(-1, 3)
    side_n = np.stack([np.cos(A), np.sin(A), 0 * A], -1).reshape(-1, 3)
    g = np.arange(-RADIUS, RADIUS, spacing)
    X, Y = np.meshgrid(g, g)
    inside = X**2 + Y**2 < RADIUS**2
    top = np.stack([X[inside], Y[inside], np.full(inside.sum(), HEIGHT)], -1)
    top_n = np.tile([0.0, 0.0, 1.0], (len(top), 1))
    return np.vstack([side, top]), np.vstack([side_n, top_n])


def _turn_about_z(deg: float) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", deg, degrees=True).as_matrix()
    return T


def _alignment(points_obj: np.ndarray, normals: np.ndarray, T_obj_cam: np.ndarray, T_fit: np.ndarray):
    """The registrar's finest levels for the cylinder's half that faces a camera at ``T_obj_cam``,
    and the alignment an ICP that ended at ``T_fit`` hands on."""
    cam = T_obj_cam[:3, 3]
    seen = np.einsum("ij,ij->i", normals, cam - points_obj) > 0
    p_cam = (points_obj[seen] - cam) @ T_obj_cam[:3, :3]
    reg = Registrar(RegistrationConfig())
    reg.set_target(points_obj, np.full_like(points_obj, 0.5))
    src = reg.frame(p_cam, np.full_like(p_cam, 0.5)).pyramid(reg.cfg)
    s, t = src.levels[-1], reg._target.levels[-1]
    dist = 0.012
    r = o3d().pipelines.registration.evaluate_registration(s, t, dist, T_fit)
    return refine.Alignment(T=T_fit, source=s, target=t, corr=np.asarray(r.correspondence_set),
                            open3d_fitness=float(r.fitness), distance=dist), reg.cfg


def _camera() -> np.ndarray:
    """A camera 1.2 m off the cylinder's side and 0.5 m above its top, looking at its centre."""
    eye, target = np.array([1.2, 0.0, HEIGHT + 0.5]), np.array([0.0, 0.0, HEIGHT / 2])
    z = (target - eye) / np.linalg.norm(target - eye)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    T = np.eye(4)
    T[:3, :3] = np.stack([x, np.cross(z, x), z], 1)
    T[:3, 3] = eye
    return T


def test_a_turn_about_the_free_axis_stays_at_the_guess_and_a_pinned_shift_takes_the_fit():
    points, normals = _capped_cylinder()
    T_true = _camera()
    # the fit turned 25 deg about the axis (it fits as well there); the guess is 1 deg about it
    # and 6 mm too high, which the top pins (a shift sideways would be part turn about the axis)
    T_fit = _turn_about_z(25.0) @ T_true
    init = _turn_about_z(1.0) @ T_true
    init[:3, 3] += [0.0, 0.0, 0.006]
    a, cfg = _alignment(points, normals, T_true, T_fit)
    held = refine.hold_weak(a, init, HOLD, cfg)
    assert held.held == 1  # the turn about the axis, nothing else
    expected = _turn_about_z(1.0) @ T_true  # the guess's turn, the fit's place
    rot, tr = pose_error(held.T, expected)
    assert rot < 0.1 and tr < 0.5, (rot, tr)  # deg, mm
    slid, _ = pose_error(held.T, T_fit)
    assert slid > 20.0


def test_a_view_that_pins_every_direction_is_left_as_the_fit_had_it():
    points, normals = _capped_cylinder()
    # a notch cut out of the top breaks the symmetry: the top's edge now pins the turn
    keep = ~((points[:, 2] > HEIGHT - 1e-6) & (points[:, 0] > 0.05) & (np.abs(points[:, 1]) < 0.06))
    notch_x = np.arange(0.05, RADIUS, 0.004)
    notch_z = np.arange(HEIGHT - 0.05, HEIGHT, 0.004)
    X, Z = np.meshgrid(notch_x, notch_z)
    walls = [np.stack([X.ravel(), np.full(X.size, s * 0.06), Z.ravel()], -1) for s in (-1, 1)]
    wall_n = [np.tile([0.0, -s, 0.0], (X.size, 1)) for s in (-1, 1)]
    g = np.arange(-0.06, 0.06, 0.004)
    Xf, Yf = np.meshgrid(notch_x, g)
    floor = np.stack([Xf.ravel(), Yf.ravel(), np.full(Xf.size, HEIGHT - 0.05)], -1)
    points = np.vstack([points[keep], *walls, floor])
    normals = np.vstack([normals[keep], *wall_n, np.tile([0.0, 0.0, 1.0], (len(floor), 1))])
    T_true = _camera()
    init = _turn_about_z(3.0) @ T_true
    a, cfg = _alignment(points, normals, T_true, T_true)
    held = refine.hold_weak(a, init, HOLD, cfg)
    assert held is a and held.held == 0



def test_a_weak_slide_is_not_held():
    """A face-on plane leaves its slide free; the prediction is what trails along it, so the fit's slide stays."""
    g = np.arange(-0.3, 0.3, 0.004)
    X, Y = np.meshgrid(g, g)
    points = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], -1)  # the plane z = 0, seen from above
    normals = np.tile([0.0, 0.0, 1.0], (len(points), 1))
    T_true = np.eye(4)
    T_true[:3, :3] = np.diag([1.0, -1.0, -1.0])  # looking down
    T_true[:3, 3] = [0.0, 0.0, 1.0]
    slid = T_true.copy()
    slid[:3, 3] += [0.03, 0.0, 0.0]
    a, cfg = _alignment(points, normals, T_true, slid)
    held = refine.hold_weak(a, T_true, HOLD, cfg)
    # the turn about the normal is weak too, and held (at the guess's, which is the fit's here)
    assert held.held == 1
    _, tr = pose_error(held.T, slid)
    assert tr < 1.0  # mm: the slide is the fit's
