"""SSIM and its analytic gradient against finite differences."""

import numpy as np

from pz.ssim import ssim


def test_ssim_of_an_image_with_itself_is_one():
    x = np.random.default_rng(0).uniform(0, 1, (20, 24, 3)).astype(np.float32)
    assert abs(ssim(x, x) - 1.0) < 1e-5
    assert ssim(x, np.clip(x + 0.2 * np.random.default_rng(1).normal(size=x.shape), 0, 1).astype(np.float32)) < 0.9


def test_ssim_gradient_equals_finite_differences():
    rng = np.random.default_rng(2)
    x = rng.uniform(0.2, 0.8, (16, 18, 3)).astype(np.float64)
    y = rng.uniform(0.2, 0.8, (16, 18, 3)).astype(np.float64)
    _, g = ssim(x, y, grad=True)  # in float64, so that the differences measure the formula, not rounding
    eps = 1e-5
    for idx in [(0, 0, 0), (5, 7, 1), (15, 17, 2), (8, 0, 0), (3, 12, 2)]:  # corners, edges and inside
        xp, xm = x.copy(), x.copy()
        xp[idx] += eps
        xm[idx] -= eps
        num = (ssim(xp, y) - ssim(xm, y)) / (2 * eps)
        assert abs(num - g[idx]) <= 1e-5 * abs(g[idx]) + 1e-9, (idx, num, g[idx])
