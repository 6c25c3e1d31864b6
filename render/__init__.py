"""Gaussian splatting, its gradients and Fisher information, in Taichi (CPU by default).

Importing this package compiles nothing and picks no arch: ``render.backend.ensure_init``
does that on first use.
"""
