"""Lazy Taichi initialisation: the arch is chosen on first use, never at import.

The arch comes from the argument, else the environment variable ``PZ_TAICHI_ARCH``
(cpu, cuda, vulkan, metal, gpu), else cpu. Taichi's offline kernel cache stays on so
kernels compile once per machine; ``PZ_TAICHI_CACHE`` moves it to another folder.
``PZ_TAICHI_THREADS`` caps the CPU threads (default: all cores).
"""

from __future__ import annotations

import os

ARCHS = ("cpu", "cuda", "vulkan", "metal", "gpu")
_state: dict = {}


def ensure_init(arch: str | None = None) -> str:
    """Initialise Taichi once; returns the arch name in use.

    A later call asking for a different arch than the one running is an error rather
    than a silent switch (Taichi cannot change arch without resetting every kernel).
    """
    want = (arch or os.environ.get("PZ_TAICHI_ARCH") or "cpu").lower()
    if want not in ARCHS:
        raise ValueError(f"unknown Taichi arch {want!r}; valid: {list(ARCHS)}")
    if "arch" in _state:
        if arch is not None and want != _state["arch"]:
            raise RuntimeError(f"Taichi already runs on {_state['arch']!r}; cannot switch to {want!r}")
        return _state["arch"]
    import taichi as ti

    kwargs = dict(arch=getattr(ti, want), offline_cache=True, log_level=ti.WARN, default_fp=ti.f32,
                  debug=False)
    if os.environ.get("PZ_TAICHI_CACHE"):  # where compiled kernels are kept (Taichi's default otherwise)
        kwargs["offline_cache_file_path"] = os.environ["PZ_TAICHI_CACHE"]
    if want == "cpu":
        kwargs["cpu_max_num_threads"] = int(os.environ.get("PZ_TAICHI_THREADS", 0)) or (os.cpu_count() or 1)
    ti.init(**kwargs)
    _state["arch"] = want
    return want
