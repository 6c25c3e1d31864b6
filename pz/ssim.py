"""SSIM with an 11x11 Gaussian window (sigma 1.5), and its gradient, on NumPy images.

The same definition as 3DGS and SplaTAM use (zero padding at the border, mean over pixels
and channels). The gradient is analytic: SSIM is a function of five local moments, each a
linear filter of the image, and the filter is its own adjoint (symmetric kernel, zero padding).
"""

from __future__ import annotations

import numpy as np

C1, C2 = 0.01**2, 0.03**2


def _blur(a: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.GaussianBlur(a, (11, 11), 1.5, borderType=cv2.BORDER_CONSTANT)


def ssim(x: np.ndarray, y: np.ndarray, grad: bool = False):
    """Mean SSIM of x and y ([H, W, C] in [0, 1], float32 or float64, computed in the wider of
    the two); with ``grad``, also dSSIM/dx [H, W, C]."""
    dt = np.result_type(np.asarray(x).dtype, np.asarray(y).dtype, np.float32)
    x = np.ascontiguousarray(x, dt)
    y = np.ascontiguousarray(y, dt)
    mx, my = _blur(x), _blur(y)
    sxx = _blur(x * x) - mx * mx
    syy = _blur(y * y) - my * my
    sxy = _blur(x * y) - mx * my
    a1, a2 = 2 * mx * my + C1, 2 * sxy + C2
    b1, b2 = mx * mx + my * my + C1, sxx + syy + C2
    s = (a1 * a2) / (b1 * b2)
    value = float(s.mean())
    if not grad:
        return value
    n = s.size
    d_mx = (2 * my * a2 / (b1 * b2) - 2 * mx * s / b1) / n  # partials of S at fixed second moments
    d_sxx = -s / b2 / n
    d_sxy = 2 * a1 / (b1 * b2) / n
    # sxx = blur(x^2) - mx^2, sxy = blur(xy) - mx my: chain through the moments, then the adjoint blur
    g = _blur(d_mx - 2 * mx * d_sxx - my * d_sxy) + 2 * x * _blur(d_sxx) + y * _blur(d_sxy)
    return value, g
