"""The ray-cast RGB-D sensor: exact depth, exact masks, fast path = reference, determinism."""

import math

import numpy as np
import pytest

from pz.geometry import planar_pose
from pz.sim import Action, AgentPose, CameraConfig, SimConfig, World, camera_pose, load_object
from pz.sim.sensor import DepthNoiseConfig, RaycastRenderer, add_depth_noise
from pz.sim.shading import compose_numpy

FAR_AWAY = planar_pose(500.0, 500.0, 0.0)  # the object out of every view


@pytest.mark.parametrize("fast", [True, False])
def test_depth_of_floor_plane_equals_analytic_value(plane_scene, fast):
    cam = CameraConfig(width=96, height=80, hfov_deg=90.0, height_m=1.2, tilt_deg=25.0)
    r = RaycastRenderer(plane_scene.mesh, load_object("crate").mesh, cam, fast=fast)
    T = camera_pose(AgentPose(x=0.3, y=-0.2, yaw=0.7), cam)
    _, depth, mask = r.render(T, FAR_AWAY)
    K = cam.K
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones(u.shape)], -1)
    d_w = d_cam @ T[:3, :3].T
    with np.errstate(divide="ignore"):
        z = np.where(d_w[..., 2] < 0, -T[2, 3] / d_w[..., 2], np.inf)  # ray parameter = z-depth
    hits_floor = np.isfinite(z) & (z <= cam.far) & (np.linalg.norm(d_w[..., :2] * z[..., None] + T[:2, 3], axis=-1,
                                                                   ord=np.inf) < 5.9)
    assert hits_floor.sum() > 0.4 * depth.size
    assert np.abs(depth[hits_floor] - z[hits_floor]).max() <= 1e-4
    assert not mask.any()


def _projected_silhouette(mesh, T_cam_obj, cam: CameraConfig) -> np.ndarray:
    """Independent mask: pixels whose centre falls in some projected triangle (no occluders)."""
    p = mesh.vertices @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
    assert (p[:, 2] > 0.1).all()
    uv = (p[:, :2] / p[:, 2:3]) * np.diag(cam.K)[:2] + cam.K[:2, 2]
    img = np.zeros((cam.height, cam.width), bool)
    for a, b, c in uv[mesh.triangles]:
        lo = np.maximum(np.floor(np.minimum(np.minimum(a, b), c)).astype(int), 0)
        hi = np.minimum(np.ceil(np.maximum(np.maximum(a, b), c)).astype(int), [cam.width - 1, cam.height - 1])
        if (hi < lo).any():
            continue
        x, y = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
        q = np.stack([x, y], -1).astype(float)
        def cross(o, d):  # z of (d - o) x (q - o)
            return (d[0] - o[0]) * (q[..., 1] - o[1]) - (d[1] - o[1]) * (q[..., 0] - o[0])

        e = [cross(a, b), cross(b, c), cross(c, a)]
        inside = ((e[0] >= 0) & (e[1] >= 0) & (e[2] >= 0)) | ((e[0] <= 0) & (e[1] <= 0) & (e[2] <= 0))
        img[y[inside], x[inside]] = True
    return img


@pytest.mark.parametrize("name", ["crate", "armchair", "robot", "jug"])
def test_mask_matches_independent_projection_of_the_object(plane_scene, name):
    cam = CameraConfig(width=320, height=320)
    target = load_object(name)
    r = RaycastRenderer(plane_scene.mesh, target.mesh, cam)
    agent = AgentPose(x=0.0, y=0.0, yaw=0.0)
    T_wc = camera_pose(agent, cam)
    for k, (d, lat, yaw) in enumerate([(1.3, 0.1, 0.4), (2.0, -0.3, 2.5), (1.6, 0.0, -1.2)]):
        T_wo = planar_pose(d, lat, yaw)
        _, depth, mask = r.render(T_wc, T_wo)
        ref = _projected_silhouette(target.mesh, np.linalg.inv(T_wc) @ T_wo, cam)
        iou = (mask & ref).sum() / (mask | ref).sum()
        assert iou >= 0.99, (name, k, iou)
        assert (depth[mask] > 0).all()


def test_fast_shading_equals_numpy_reference():
    w = World(SimConfig(scene="apartment", object="jug", camera=CameraConfig(width=128, height=128)))
    w.reset(3)
    r = w.renderer
    for action in [Action.STAY, Action.TURN_LEFT, Action.FORWARD]:
        w.step(action)
        h = r.cast(camera_pose(w.agent, w.cfg.camera), w.T_world_obj)
        rgb_f, depth_f, mask_f = r._composer.compose(h, r.cam.near, r.cam.far)
        rgb_r, depth_r, mask_r = compose_numpy(h, r.scene_mesh, r.object_mesh, r.lights, r.cam.near, r.cam.far)
        assert np.array_equal(mask_f, mask_r)
        assert np.array_equal(depth_f, depth_r)
        diff = np.abs(rgb_f.astype(int) - rgb_r.astype(int))
        # float rounding may move a texel lookup across a texel border on rare pixels
        assert (diff.max(axis=1) <= 1).mean() >= 0.999
        assert diff.mean() < 0.05


def test_same_seed_gives_bit_identical_observations():
    cfg = SimConfig(scene="storage", object="robot", camera=CameraConfig(width=64, height=64))
    actions = np.random.default_rng(7).choice([0, 1, 1, 2, 3], size=40)
    runs = []
    for _ in range(2):
        w = World(cfg)
        obs = [w.reset(11)] + [w.step(Action(a)) for a in actions]
        runs.append(obs)
    for a, b in zip(*runs):
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth) and np.array_equal(a.mask, b.mask)
        assert np.array_equal(a.T_world_cam, b.T_world_cam)
    other = World(cfg).reset(12)
    assert not np.array_equal(other.rgb, runs[0][0].rgb)


def test_colour_of_a_surface_point_does_not_depend_on_the_viewpoint():
    """Lights are fixed in the world: a uniform floor looks the same from every camera (no headlight)."""
    from conftest import floor_scene

    cam = CameraConfig(width=128, height=128)
    r = RaycastRenderer(floor_scene(flat=True).mesh, load_object("crate").mesh, cam)
    p_world = np.array([1.7, 0.35, 0.0])
    colours = []
    for pose in [
        AgentPose(x=0.0, y=0.0, yaw=0.1),
        AgentPose(x=0.5, y=-1.0, yaw=1.0),
        AgentPose(x=3.5, y=0.0, yaw=math.pi),
    ]:
        T = camera_pose(pose, cam)
        rgb, depth, _ = r.render(T, FAR_AWAY)
        p = np.linalg.inv(T) @ np.append(p_world, 1.0)
        u, v = cam.K[0, 0] * p[0] / p[2] + cam.K[0, 2], cam.K[1, 1] * p[1] / p[2] + cam.K[1, 2]
        iu, iv = int(round(u)), int(round(v))
        assert 0 <= iu < cam.width and 0 <= iv < cam.height and depth[iv, iu] > 0
        colours.append(rgb[iv, iu].astype(int))
    colours = np.array(colours)
    assert np.abs(colours - colours[0]).max() <= 1  # rounding only


def test_depth_noise_is_off_by_default_and_matches_its_model_when_on():
    assert not DepthNoiseConfig().enabled
    depth = np.full((200, 200), 2.0, np.float32)
    depth[:10] = 0.0
    cfg = DepthNoiseConfig(enabled=True)
    noisy = add_depth_noise(depth, cfg, np.random.default_rng(0))
    assert (noisy[:10] == 0).all()
    res = (noisy[10:] - depth[10:]).ravel().astype(np.float64)
    sigma = cfg.base + cfg.quad * (2.0 - 0.4) ** 2
    n = res.size
    stat = float((res**2).sum() / sigma**2)  # chi-square with n degrees of freedom
    from scipy.stats import chi2

    assert chi2.ppf(0.0005, n) < stat < chi2.ppf(0.9995, n)
    assert abs(res.mean()) < 4 * sigma / math.sqrt(n)
