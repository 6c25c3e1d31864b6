"""render/: the Taichi splatting against its NumPy twin, finite differences and FisherRF's promise."""

import subprocess
import sys

import numpy as np
import pytest

from render import Camera, Gaussians, eig, fisher, load_ply, render, render_backward, save_ply
from render.reference import backward_reference, fisher_reference, jacobian_reference, render_reference


def _scene(seed: int, n: int = 14, iso: bool = False) -> Gaussians:
    """Overlapping Gaussians in front of the camera, plus one behind it and one far off-screen."""
    rng = np.random.default_rng(seed)
    means = rng.normal(0, 0.35, (n, 3)) + [0, 0, 2.5]
    means[0] = [0.1, 0.0, -1.0]  # behind the camera: clipped
    means[1] = [9.0, 0.0, 2.5]  # far outside the image
    means[2] = [-0.95, 0.2, 2.0]  # straddles the image's left border
    scales = rng.uniform(0.05, 0.3, (n, 1 if iso else 3))
    return Gaussians(means=means, quats=rng.normal(0, 1, (n, 4)), log_scales=np.log(scales),
                     opacity_logits=rng.normal(0, 1.0, n), rgb=rng.uniform(0, 1, (n, 3)))


CAM = Camera(K=np.array([[42.0, 0, 23.5], [0, 42.0, 19.5], [0, 0, 1]]), T_cam_world=np.eye(4), width=48, height=40)


@pytest.mark.parametrize("seed,iso", [(0, False), (1, False), (2, True)])
def test_render_equals_numpy_reference(seed, iso):
    g = _scene(seed, iso=iso)
    ours, ref = render(g, CAM), render_reference(g, CAM)
    assert ref.alpha.max() > 0.5  # the scene really overlaps
    for a, b in ((ours.rgb, ref.rgb), (ours.depth, ref.depth), (ours.alpha, ref.alpha)):
        assert np.abs(a - b).max() <= 1e-5


def test_early_termination_matches_reference_on_opaque_stacks():
    rng = np.random.default_rng(5)
    n = 40
    g = Gaussians(
        means=np.c_[rng.normal(0, 0.05, (n, 2)), np.linspace(2.0, 3.0, n)],
        quats=np.tile([1.0, 0, 0, 0], (n, 1)),
        log_scales=np.full((n, 1), np.log(0.25)),
        opacity_logits=np.full(n, 4.0),
        rgb=rng.uniform(0, 1, (n, 3)),
    )
    ours, ref = render(g, CAM), render_reference(g, CAM)
    assert ref.alpha.max() > 0.9998  # pixels stopped at T < 1e-4 (without the stop T would be ~1e-60)
    assert np.abs(ours.rgb - ref.rgb).max() <= 1e-5 and np.abs(ours.depth - ref.depth).max() <= 1e-5


def _fd_jacobian(g):
    """Central differences at two steps; entries where they disagree sit on a cut-off and are left out."""
    J1 = jacobian_reference(g, CAM, eps=1e-6)
    J2 = jacobian_reference(g, CAM, eps=5e-7)
    return J1, J2


@pytest.fixture(scope="module", params=[False, True], ids=["anisotropic", "isotropic"])
def fd_scene(request):
    g = _scene(3, iso=request.param)
    return g, *_fd_jacobian(g)


def test_backward_equals_central_finite_differences(fd_scene):
    g, J1, J2 = fd_scene
    rng = np.random.default_rng(9)
    d_rgb, d_depth, d_alpha = rng.normal(size=(40, 48, 3)), rng.normal(size=(40, 48)), rng.normal(size=(40, 48))
    ours = render_backward(g, CAM, d_rgb, d_depth, d_alpha).flat()
    fd1, fd2 = backward_reference(J1, d_rgb, d_depth, d_alpha), backward_reference(J2, d_rgb, d_depth, d_alpha)
    # per parameter kind; floored, as an isotropic set's rotation has no effect at all
    scale = np.maximum(np.abs(fd1).max(axis=0, keepdims=True), 1e-2 * np.abs(fd1).max())
    smooth = np.abs(fd1 - fd2) <= 1e-4 * scale
    assert smooth.mean() > 0.9
    rel = np.abs(ours - fd1) / np.maximum(np.abs(fd1), 1e-2 * scale)
    assert rel[smooth].max() <= 1e-3
    assert np.all(ours[:2] == 0)  # clipped and off-screen Gaussians get no gradient


def test_fisher_equals_sum_of_squared_per_pixel_jacobians(fd_scene):
    g, J1, J2 = fd_scene
    ours = fisher(g, CAM)
    ref, ref2 = fisher_reference(J1), fisher_reference(J2)
    scale = np.maximum(np.abs(ref).max(axis=0, keepdims=True), 1e-2 * np.abs(ref).max())
    smooth = np.abs(ref - ref2) <= 1e-4 * scale
    assert smooth.mean() > 0.9
    rel = np.abs(ours - ref) / np.maximum(np.abs(ref), 1e-2 * scale)
    assert rel[smooth].max() <= 1e-3
    # a mask keeps only its pixels
    mask = np.zeros((40, 48), bool)
    mask[10:30, 5:25] = True
    rel_m = np.abs(fisher(g, CAM, mask) - fisher_reference(J1, mask)) / np.maximum(np.abs(fisher_reference(J1, mask)),
                                                                                  1e-2 * scale)
    assert rel_m[smooth].max() <= 1e-3


def _look_at(eye, target=(0, 0, 0)):
    eye, target = np.asarray(eye, float), np.asarray(target, float)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0, 0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])  # rows: camera axes in the world
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, -R @ eye
    return T


def test_eig_ranks_an_unseen_side_above_a_view_already_trained():
    rng = np.random.default_rng(4)
    n = 400
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    g = Gaussians(means=0.3 * d, quats=np.tile([1.0, 0, 0, 0], (n, 1)), log_scales=np.full((n, 1), np.log(0.04)),
                  opacity_logits=np.full(n, 2.0), rgb=0.5 + 0.5 * d)
    K = np.array([[60.0, 0, 31.5], [0, 60.0, 31.5], [0, 0, 1]])
    seen = Camera(K=K, T_cam_world=_look_at([1.5, 0, 0.2]), width=64, height=64)
    unseen = Camera(K=K, T_cam_world=_look_at([-1.5, 0, 0.2]), width=64, height=64)
    H_train = fisher(g, seen)
    H = fisher(g, [seen, unseen])
    scores = eig(H, H_train)
    assert scores.shape == (2,)
    assert scores[1] > scores[0]


def test_ply_round_trip_keeps_every_parameter(tmp_path):
    for iso in (False, True):
        g = _scene(6, iso=iso)
        save_ply(tmp_path / "g.ply", g)
        back = load_ply(tmp_path / "g.ply", isotropic=iso)
        for name in ("means", "quats", "log_scales", "opacity_logits", "rgb"):
            assert np.allclose(getattr(back, name), getattr(g, name), atol=1e-6), name
    text = (tmp_path / "g.ply").read_bytes().split(b"end_header")[0].decode()
    for prop in ("f_dc_0", "opacity", "scale_2", "rot_3"):
        assert f"property float {prop}" in text
    (tmp_path / "bad.ply").write_bytes(b"ply\nformat ascii 1.0\nend_header\n")
    with pytest.raises(ValueError, match="bad.ply"):
        load_ply(tmp_path / "bad.ply")


def test_bad_inputs_are_clear_errors():
    g = _scene(0)
    with pytest.raises(ValueError, match="means"):
        Gaussians(means=np.zeros((3, 2)), quats=g.quats[:3], log_scales=g.log_scales[:3],
                  opacity_logits=g.opacity_logits[:3], rgb=g.rgb[:3])
    with pytest.raises(ValueError, match="rows"):
        Gaussians(means=g.means, quats=g.quats[:3], log_scales=g.log_scales, opacity_logits=g.opacity_logits, rgb=g.rgb)
    with pytest.raises(TypeError, match="floating"):
        Gaussians(means=g.means.astype(int), quats=g.quats, log_scales=g.log_scales, opacity_logits=g.opacity_logits,
                  rgb=g.rgb)
    with pytest.raises(ValueError, match="NaN"):
        Gaussians(means=np.full((14, 3), np.nan), quats=g.quats, log_scales=g.log_scales,
                  opacity_logits=g.opacity_logits, rgb=g.rgb)
    with pytest.raises(ValueError, match="d_rgb"):
        render_backward(g, CAM, np.zeros((4, 4, 3)), np.zeros((40, 48)), np.zeros((40, 48)))
    with pytest.raises(ValueError, match="shape"):
        eig(np.zeros((2, 3, 14)), np.zeros((4, 14)))


def test_empty_and_all_culled_sets_render_empty_images():
    empty = Gaussians(
        means=np.zeros((0, 3)),
        quats=np.zeros((0, 4)),
        log_scales=np.zeros((0, 3)),
        opacity_logits=np.zeros(0),
        rgb=np.zeros((0, 3)),
    )
    assert render(empty, CAM).alpha.max() == 0
    behind = _scene(0)
    behind.means[:, 2] = -5.0
    r = render(behind, CAM)
    assert r.alpha.max() == 0 and fisher(behind, CAM).max() == 0


def test_importing_render_compiles_nothing_and_picks_no_arch():
    code = "import sys, render; print('taichi' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_backward_reusing_the_forward_pass_gives_the_same_gradients():
    g = _scene(8)
    rng = np.random.default_rng(1)
    d = rng.normal(size=(40, 48, 3)), rng.normal(size=(40, 48)), rng.normal(size=(40, 48))
    fwd = render(g, CAM)
    assert np.array_equal(render_backward(g, CAM, *d, forward=fwd).flat(), render_backward(g, CAM, *d).flat())
    with pytest.raises(ValueError, match="another"):
        render_backward(_scene(9), CAM, *d, forward=fwd)


def test_rendered_images_are_read_only_views_so_a_reused_forward_pass_cannot_be_altered():
    g = _scene(10)
    fwd = render(g, CAM)
    for img in (fwd.rgb, fwd.depth, fwd.alpha):
        with pytest.raises(ValueError, match="read-only"):
            img[0, 0] = 1.0
    edited = fwd.rgb.copy()  # a copy is the caller's to change, and leaves the pass alone
    edited[:] = 0.5
    assert np.array_equal(fwd.rgb, render(g, CAM).rgb)


def test_isotropic_sets_have_exactly_zero_rotation_gradient_and_fisher():
    g = _scene(11, iso=True)
    rng = np.random.default_rng(2)
    d = rng.normal(size=(40, 48, 3)), rng.normal(size=(40, 48)), rng.normal(size=(40, 48))
    assert np.abs(render(g, CAM).alpha).max() > 0.5
    assert np.count_nonzero(render_backward(g, CAM, *d).quats) == 0
    H = fisher(g, CAM)
    assert np.count_nonzero(H[:, 3:7]) == 0 and H[:, 7].max() > 0  # the one scale is informative


def test_images_cut_mid_tile_give_the_pixels_gradients_and_fisher_of_a_larger_image():
    """Width and height not multiples of 16: the edge tiles' partial rows and columns."""
    g = _scene(12)
    K = CAM.K
    small, big = (
        Camera(K=K, T_cam_world=np.eye(4), width=45, height=37),
        Camera(K=K, T_cam_world=np.eye(4), width=48, height=48),
    )
    ours, ref = render(g, small), render_reference(g, small)
    assert ref.alpha.max() > 0.5
    for a, b in ((ours.rgb, ref.rgb), (ours.depth, ref.depth), (ours.alpha, ref.alpha)):
        assert np.abs(a - b).max() <= 1e-5
    # pixels are independent: the small image is the big one's top-left corner, and so are the
    # gradient of a loss on those pixels only and the Fisher information of a mask over them
    full = render(g, big)
    assert np.abs(full.rgb[:37, :45] - ours.rgb).max() <= 1e-6
    rng = np.random.default_rng(3)
    d = rng.normal(size=(37, 45, 3)), rng.normal(size=(37, 45)), rng.normal(size=(37, 45))
    d_big = [np.zeros((48, 48) + a.shape[2:]) for a in d]
    for a, b in zip(d_big, d):
        a[:37, :45] = b
    g_small, g_big = render_backward(g, small, *d).flat(), render_backward(g, big, *d_big).flat()
    assert np.abs(g_small - g_big).max() <= 1e-5 * np.abs(g_big).max()
    mask = np.zeros((48, 48), bool)
    mask[:37, :45] = True
    H_small, H_big = fisher(g, small), fisher(g, big, mask)
    assert np.abs(H_small - H_big).max() <= 1e-5 * np.abs(H_big).max()


def test_depth_order_is_depth_then_index_as_a_stable_sort_gives():
    from render.splat import _depth_order

    rng = np.random.default_rng(4)
    # many levels: short runs of equal depths; few: long runs (the exact-sort fallback)
    for n, levels in ((1, 3), (50, 4), (2000, 30), (2000, 700), (2000, 2000), (5000, 1)):
        key = rng.integers(1, levels + 1, n).astype(np.float32)
        key[rng.uniform(size=n) < 0.2] = np.inf  # culled
        n_vis = int(np.isfinite(key).sum())
        expected = np.argsort(key, kind="stable")[:n_vis]
        assert np.array_equal(_depth_order(key, n_vis), expected)
