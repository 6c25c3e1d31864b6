"""A slow, plain NumPy (float64) twin of the splatting functions, for the tests only.

It follows the same rules as the Taichi kernels (EWA projection with 0.3 dilation, a
footprint limited to the square of half-side r = ceil(3 sigma_max) around the projected
centre (and so to the 16x16 tiles that square touches), depth order, front-to-back
compositing, alpha clamped at 0.99 and skipped below 1/255, a pixel stops when its
transmittance would fall below 1e-4), one Gaussian at a time over all pixels. Gradients
and Fisher information are taken from central differences of this forward.
"""

from __future__ import annotations

import numpy as np

from .types import Camera, Gaussians, RenderResult

TILE = 16
ALPHA_MAX = 0.99
ALPHA_MIN = 1.0 / 255.0
T_MIN = 1e-4
DILATION = 0.3


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """[N, 3, 3] rotation matrices of (w, x, y, z) quaternions (normalised first)."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], 1)


def project(g: Gaussians, cam: Camera, with_radius: bool = False):
    """Per Gaussian: mean2d [N,2], conic [N,3] (a, b, c), opacity [N], z [N], tile rect [N,4], visible [N]."""
    means = g.means.astype(np.float64)
    R, t = cam.T_cam_world[:3, :3], cam.T_cam_world[:3, 3]
    p = means @ R.T + t
    x, y, z = p.T
    fx, fy, cx, cy = cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]
    visible = (z > cam.near) & (z < cam.far)
    zs = np.where(visible, z, 1.0)
    Rq = quat_to_rot(g.quats.astype(np.float64))
    s = np.exp(g.log_scales.astype(np.float64))
    s = np.repeat(s, 3, axis=1) if g.isotropic else s
    M = Rq * s[:, None, :]
    cov = M @ M.transpose(0, 2, 1)
    cov_c = R @ cov @ R.T
    J = np.zeros((len(means), 2, 3))
    J[:, 0, 0] = fx / zs
    J[:, 0, 2] = -fx * x / zs**2
    J[:, 1, 1] = fy / zs
    J[:, 1, 2] = -fy * y / zs**2
    cov2 = J @ cov_c @ J.transpose(0, 2, 1)
    a, b, c = cov2[:, 0, 0] + DILATION, cov2[:, 0, 1], cov2[:, 1, 1] + DILATION
    det = a * c - b * b
    visible &= det > 0
    det = np.where(visible, det, 1.0)
    conic = np.stack([c / det, -b / det, a / det], 1)
    mid = 0.5 * (a + c)
    lam = mid + np.sqrt(np.maximum(0.1, mid * mid - det))
    radius = np.ceil(3.0 * np.sqrt(lam))
    mean2d = np.stack([fx * x / zs + cx, fy * y / zs + cy], 1)
    tx, ty = (cam.width + TILE - 1) // TILE, (cam.height + TILE - 1) // TILE
    rect = np.stack([
        np.clip(np.floor((mean2d[:, 0] - radius) / TILE), 0, tx),
        np.clip(np.floor((mean2d[:, 1] - radius) / TILE), 0, ty),
        np.clip(np.floor((mean2d[:, 0] + radius) / TILE) + 1, 0, tx),
        np.clip(np.floor((mean2d[:, 1] + radius) / TILE) + 1, 0, ty),
    ], 1).astype(np.int64)
    visible &= (rect[:, 2] > rect[:, 0]) & (rect[:, 3] > rect[:, 1])
    opacity = 1.0 / (1.0 + np.exp(-g.opacity_logits.astype(np.float64)))
    if with_radius:
        return mean2d, conic, opacity, z, rect, visible, radius
    return mean2d, conic, opacity, z, rect, visible


def render_reference(g: Gaussians, cam: Camera) -> RenderResult:
    mean2d, conic, opacity, z, rect, visible, radius = project(g, cam, with_radius=True)
    H, W = cam.height, cam.width
    v, u = np.mgrid[0:H, 0:W]
    u, v = u.ravel().astype(np.float64), v.ravel().astype(np.float64)
    tile_u, tile_v = (u // TILE).astype(np.int64), (v // TILE).astype(np.int64)
    C = np.zeros((H * W, 3))
    D = np.zeros(H * W)
    T = np.ones(H * W)
    done = np.zeros(H * W, bool)
    rgb = g.rgb.astype(np.float64)
    order = np.argsort(z, kind="stable")
    for i in order:
        if not visible[i]:
            continue
        x0, y0, x1, y1 = rect[i]
        dx, dy = mean2d[i, 0] - u, mean2d[i, 1] - v
        live = ~done & (tile_u >= x0) & (tile_u < x1) & (tile_v >= y0) & (tile_v < y1)
        live &= (np.abs(dx) <= radius[i]) & (np.abs(dy) <= radius[i])
        a, b, c = conic[i]
        power = -0.5 * (a * dx * dx + c * dy * dy) - b * dx * dy
        alpha = np.minimum(ALPHA_MAX, opacity[i] * np.exp(power))
        live &= (power <= 0) & (alpha >= ALPHA_MIN)
        T_next = T * (1.0 - alpha)
        stop = live & (T_next < T_MIN)
        done |= stop
        live &= ~stop
        w = np.where(live, alpha * T, 0.0)
        C += w[:, None] * rgb[i]
        D += w * z[i]
        T = np.where(live, T_next, T)
    return RenderResult(rgb=C.reshape(H, W, 3), depth=D.reshape(H, W), alpha=(1.0 - T).reshape(H, W))


def _stack(res: RenderResult) -> np.ndarray:
    """[H*W, 5]: r, g, b, depth, alpha."""
    return np.concatenate([res.rgb.reshape(-1, 3), res.depth.reshape(-1, 1), res.alpha.reshape(-1, 1)], 1)


def jacobian_reference(g: Gaussians, cam: Camera, eps: float = 1e-5) -> np.ndarray:
    """[H*W, 5, N, P]: central-difference derivative of every output of every pixel with respect
    to every parameter (flat layout of ``Gaussians.flat``)."""
    flat = g.flat().astype(np.float64)
    n, p = flat.shape
    out = np.zeros((cam.height * cam.width, 5, n, p))
    for i in range(n):
        for j in range(p):
            hi, lo = flat.copy(), flat.copy()
            hi[i, j] += eps
            lo[i, j] -= eps
            f_hi = _stack(render_reference(_from_flat64(hi, g.isotropic), cam))
            f_lo = _stack(render_reference(_from_flat64(lo, g.isotropic), cam))
            out[:, :, i, j] = (f_hi - f_lo) / (2 * eps)
    return out


def backward_reference(J: np.ndarray, d_rgb, d_depth, d_alpha) -> np.ndarray:
    """[N, P] gradient of L given dL/d(outputs), from the Jacobian of ``jacobian_reference``."""
    dL = np.concatenate([d_rgb.reshape(-1, 3), d_depth.reshape(-1, 1), d_alpha.reshape(-1, 1)], 1)
    return np.einsum("kc,kcnp->np", dL, J)


def fisher_reference(J: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
    """[N, P] sum over pixels (inside ``mask``) of squared derivatives of r, g, b and depth."""
    sq = (J[:, :4] ** 2).sum(axis=1)  # [H*W, N, P]
    if mask is not None:
        sq = sq[np.asarray(mask).ravel()]
    return sq.sum(axis=0)


class _Flat64:
    """A Gaussians look-alike holding float64 arrays (the dataclass would cast to float32)."""

    def __init__(self, flat, isotropic):
        s = 1 if isotropic else 3
        self.means, self.quats = flat[:, :3], flat[:, 3:7]
        self.log_scales, self.opacity_logits, self.rgb = flat[:, 7:7 + s], flat[:, 7 + s], flat[:, 8 + s:11 + s]
        self.isotropic = isotropic


def _from_flat64(flat, isotropic):
    return _Flat64(flat, isotropic)
