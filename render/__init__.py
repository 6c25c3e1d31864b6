"""Gaussian splatting, its gradients and its Fisher information, in Taichi (CPU by default).

Pure functions on NumPy arrays: ``render``, ``render_backward``, ``fisher`` and ``eig``
(FisherRF's score), with 3DGS-layout PLY files through ``save_ply`` / ``load_ply``.
Importing this package compiles nothing and picks no arch: ``render.backend.ensure_init``
does that on first use (``PZ_TAICHI_ARCH``, cpu by default).
"""

from .ply import load_ply, save_ply
from .splat import eig, fisher, render, render_backward
from .types import Camera, GaussianGrads, Gaussians, RenderResult

__all__ = [
    "Camera",
    "GaussianGrads",
    "Gaussians",
    "RenderResult",
    "render",
    "render_backward",
    "fisher",
    "eig",
    "save_ply",
    "load_ply",
]
