"""Procedural, tileable RGB textures (uint8 [S, S, 3]), deterministic for a given seed.

Every texture carries detail at the centimetre scale on purpose: colour registration
(Colored ICP) and the Gaussian model need texture, as on real surfaces.
"""

from __future__ import annotations

import numpy as np


def noise(size: int, rng: np.random.Generator, scale: float, aniso: float = 1.0) -> np.ndarray:
    """Tileable band-limited noise in [-1, 1], [size, size]; ``scale`` = feature size in texels.

    ``aniso`` > 1 stretches features along u (wood grain).
    """
    f = np.fft.fftfreq(size)
    fu, fv = np.meshgrid(f, f)
    rad = np.sqrt((fu / aniso) ** 2 + (fv * 1.0) ** 2)
    amp = np.exp(-((rad * scale) ** 2))
    amp[0, 0] = 0.0
    spec = amp * np.exp(2j * np.pi * rng.random((size, size)))
    img = np.real(np.fft.ifft2(spec))
    return img / (np.abs(img).max() + 1e-12)


def _to_uint8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)


def _grid(size: int):
    t = (np.arange(size) + 0.5) / size
    return np.meshgrid(t, t)  # u along columns, v along rows


def plaster(base, size=256, seed=0, amount=0.06) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = 0.6 * noise(size, rng, 24) + 0.4 * noise(size, rng, 4)
    return _to_uint8(np.asarray(base)[None, None] * (1.0 + amount * n[..., None]))


def wood(base, size=256, seed=0, planks=6, grain=0.12) -> np.ndarray:
    """Planks along u with per-plank tint, stretched grain and dark seams."""
    rng = np.random.default_rng(seed)
    u, v = _grid(size)
    idx = np.floor(v * planks).astype(int)
    tint = 1.0 + 0.12 * rng.standard_normal(planks)[idx]
    g = noise(size, rng, 6, aniso=8.0)
    rings = np.sin(2 * np.pi * (u * 3.0 + 0.8 * g + idx * 0.37))
    seam = np.minimum(np.abs(v * planks - np.round(v * planks)) * size / planks, 1.0)
    shade = tint * (1.0 + grain * rings + 0.05 * noise(size, rng, 3)) * (0.55 + 0.45 * seam)
    return _to_uint8(np.asarray(base)[None, None] * shade[..., None])


def _cells(size: int, n: int, rng: np.random.Generator, spread: float):
    """An n x n grid of cells: (u, v, per-cell tint [S, S], seam mask [S, S, 1] of 1.5 texels)."""
    u, v = _grid(size)
    iu, iv = np.floor(u * n).astype(int), np.floor(v * n).astype(int)
    tint = 1.0 + spread * rng.standard_normal((n, n))[iv, iu]
    du = np.abs(u * n - np.round(u * n)) * size / n
    dv = np.abs(v * n - np.round(v * n)) * size / n
    return u, v, tint, (np.minimum(du, dv) < 1.5)[..., None]


def tiles(base, grout, size=256, seed=0, n=4) -> np.ndarray:
    rng = np.random.default_rng(seed)
    _, _, tint, line = _cells(size, n, rng, 0.08)
    col = np.asarray(base)[None, None] * (tint * (1.0 + 0.04 * noise(size, rng, 5)))[..., None]
    return _to_uint8(np.where(line, np.asarray(grout)[None, None], col))


def carpet(base, size=256, seed=0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    n = 0.5 * noise(size, rng, 1.5) + 0.5 * noise(size, rng, 12)
    return _to_uint8(np.asarray(base)[None, None] * (1.0 + 0.18 * n[..., None]))


def brick(base, mortar, size=256, seed=0, rows=8, cols=4) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u, v = _grid(size)
    r = np.floor(v * rows).astype(int)
    uu = u * cols + 0.5 * (r % 2)
    c = np.floor(uu).astype(int) % cols
    tint = 1.0 + 0.15 * rng.standard_normal((rows, cols))[r, c]
    dv = np.abs(v * rows - np.round(v * rows)) * size / rows
    du = np.abs(uu - np.round(uu)) * size / cols
    line = (np.minimum(du, dv) < 2.0)[..., None]
    col = np.asarray(base)[None, None] * (tint * (1.0 + 0.08 * noise(size, rng, 3)))[..., None]
    return _to_uint8(np.where(line, np.asarray(mortar)[None, None], col))


def fabric(base, size=256, seed=0, weave=32) -> np.ndarray:
    rng = np.random.default_rng(seed)
    u, v = _grid(size)
    w = np.sin(2 * np.pi * u * weave) * np.sin(2 * np.pi * v * weave)
    n = noise(size, rng, 10)
    return _to_uint8(np.asarray(base)[None, None] * (1.0 + 0.10 * w + 0.12 * n)[..., None])


def painted(base, accent, size=256, seed=0, bands=3) -> np.ndarray:
    """Ceramic: base glaze with wavy painted bands and speckles."""
    rng = np.random.default_rng(seed)
    u, v = _grid(size)
    wave = np.sin(2 * np.pi * (v * bands + 0.15 * np.sin(2 * np.pi * u * 4)))
    band = (wave > 0.55)[..., None]
    speck = noise(size, rng, 1.2)[..., None]
    col = np.where(band, np.asarray(accent)[None, None], np.asarray(base)[None, None])
    return _to_uint8(col * (1.0 + 0.07 * speck + 0.04 * noise(size, rng, 16)[..., None]))


def panels(base, accent, size=256, seed=0, n=3) -> np.ndarray:
    """Machine panels: rectangles with seams, a stripe and bolt dots."""
    rng = np.random.default_rng(seed)
    u, v, tint, seam = _cells(size, n, rng, 0.06)
    stripe = (np.abs(v - 0.5) < 0.06)[..., None]
    fu, fv = (u * n) % 1.0, (v * n) % 1.0
    bolt = ((np.hypot(fu - 0.12, fv - 0.12) < 0.035) | (np.hypot(fu - 0.88, fv - 0.88) < 0.035))[..., None]
    col = np.where(stripe, np.asarray(accent)[None, None], np.asarray(base)[None, None] * tint[..., None])
    col = np.where(seam | bolt, col * 0.45, col)
    return _to_uint8(col * (1.0 + 0.03 * noise(size, rng, 3)[..., None]))
