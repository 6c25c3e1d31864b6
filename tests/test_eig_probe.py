"""The EIG benchmark's oracle: which ground-truth points a view sees, and the per-plan figures."""

import numpy as np
import pytest

from bench.eig import plan_figures, visible

K = np.array([[50.0, 0, 32], [0, 50.0, 32], [0, 0, 1]])


def _grid(z: float, half: float, n: int = 40) -> np.ndarray:
    g = np.linspace(-half, half, n)
    x, y = np.meshgrid(g, g)
    return np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], 1)


def test_a_point_behind_a_nearer_surface_is_hidden_and_one_beside_it_is_seen():
    front, back = _grid(2.0, 0.2), _grid(3.0, 1.2)  # a small plate in front of a wide wall, camera at the origin
    seen = visible(np.vstack([front, back]), np.eye(4), K, 64, 64)
    s_front, s_back = seen[: len(front)], seen[len(front):]
    assert s_front.all()
    hidden = (np.abs(back[:, 0]) < 0.25) & (np.abs(back[:, 1]) < 0.25)  # behind the plate (1.5x its size)
    assert not s_back[(np.abs(back[:, 0]) < 0.2) & (np.abs(back[:, 1]) < 0.2)].any()
    in_image = (np.abs(back[:, 0] / 3.0 * 50) < 31) & (np.abs(back[:, 1] / 3.0 * 50) < 31)
    assert s_back[~hidden & in_image].mean() > 0.95 and not s_back[~in_image].any()


def test_a_camera_turned_away_sees_nothing():
    T = np.eye(4)
    T[:3, :3] = np.diag([-1.0, 1.0, -1.0])  # looking along -z
    assert not visible(_grid(2.0, 0.5), T, K, 64, 64).any()


def test_eig_ranked_like_the_gain_has_rho_one_and_its_top_view_gets_the_best_gain():
    gain = np.array([5.0, 1.0, 9.0, 3.0])
    f = plan_figures(gain * 2 + 1, gain, np.random.default_rng(0))
    assert f["rho_eig"] == pytest.approx(1.0) and f["top_eig_share"] == 1.0
    assert f["random_share"] == pytest.approx(gain.mean() / 9.0) and -1 <= f["rho_random"] <= 1
    f = plan_figures(-gain, gain, np.random.default_rng(0))
    assert f["rho_eig"] == pytest.approx(-1.0) and f["top_eig_share"] == pytest.approx(1.0 / 9.0)
    assert np.isnan(plan_figures(gain, np.zeros(4), np.random.default_rng(0))["rho_eig"])  # no gain anywhere
