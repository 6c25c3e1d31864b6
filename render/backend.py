"""Lazy Taichi initialisation: the arch is chosen on first use, never at import.

The arch comes from the argument, else the environment variable ``PZ_TAICHI_ARCH``
(cpu, cuda, vulkan, metal, gpu), else cpu. Taichi's offline kernel cache stays on so
kernels compile once per machine; ``PZ_TAICHI_CACHE`` moves it to another folder.
``PZ_TAICHI_THREADS`` caps the CPU threads (default: all cores).

Taichi's front end formats a source excerpt for every syntax node it translates, for its
error messages, and does so again on every start (the offline cache is looked up after
the translation): about a third of the time to get the kernels ready. We replace that
formatter with one that gives file and line only; ``PZ_TAICHI_DEBUG_INFO=1`` keeps
Taichi's own. It also looks up and tokenises a ``ti.func``'s source again at every call
site: those lookups are memoised.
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

    # cfg_optimization off: Taichi's own control-flow-graph pass took half of the compile time
    # and LLVM's passes do the same work (measured: run times unchanged).
    kwargs = dict(arch=getattr(ti, want), offline_cache=True, log_level=ti.WARN, default_fp=ti.f32,
                  debug=False, cfg_optimization=False)
    if os.environ.get("PZ_TAICHI_CACHE"):  # where compiled kernels are kept (Taichi's default otherwise)
        kwargs["offline_cache_file_path"] = os.environ["PZ_TAICHI_CACHE"]
    if want == "cpu":
        # Taichi vectors kept as LLVM vectors: the raster's 16-pixel rows compile to SIMD code
        # (the raster about twice as fast). In this mode Taichi 1.7 cannot compile vector
        # float-to-int casts or bit casts, unary minus on vectors or matrices, integer constants
        # mixed with float vectors, or vector-typed arrays: the kernels avoid all of them.
        kwargs["real_matrix_scalarize"] = False
        # Taichi's own IR optimisations off (its whole-kernel CSE alone took half of the compile
        # time of these kernels); LLVM's passes still run: run times 0 to 10 % longer, measured
        kwargs["advanced_optimization"] = False
        kwargs["cpu_max_num_threads"] = int(os.environ.get("PZ_TAICHI_THREADS", 0)) or (os.cpu_count() or 1)
    if not os.environ.get("PZ_TAICHI_DEBUG_INFO"):
        _short_debug_info()
    _cache_sources()
    ti.init(**kwargs)
    _state["arch"] = want
    return want


def _short_debug_info() -> None:
    """Taichi's per-node error-message excerpts reduced to file and line (see the module doc)."""
    from taichi.lang.ast import ast_transformer_utils as atu

    ctx = getattr(atu, "ASTTransformerContext", None)
    if ctx is None or not hasattr(ctx, "get_pos_info"):
        return  # another Taichi layout: leave it alone

    def get_pos_info(self, node):
        return f'File "{self.file}", line {node.lineno + self.lineno_offset}, in {self.func.func.__name__}:\n'

    ctx.get_pos_info = get_pos_info


def _cache_sources() -> None:
    """Taichi's front end looks up and tokenises a function's source again at every call site
    of a ``ti.func``; sources do not change while a process runs, so the lookups are memoised."""
    import functools

    try:
        from taichi.lang import kernel_impl as ki
        from taichi.lang.ast import checkers
    except ImportError:
        return  # another Taichi layout: leave it alone

    def memoised(fn):
        cached = functools.lru_cache(maxsize=None)(fn)

        @functools.wraps(fn)
        def lookup(obj):
            try:
                return cached(obj)
            except TypeError:  # an unhashable object: look it up as Taichi would
                return fn(obj)

        lookup.memoised = True
        return lookup

    for mod in (ki, checkers):
        for name in ("getsourcelines", "getsourcefile"):
            fn = getattr(mod, name, None)
            if fn is None or getattr(fn, "memoised", False):
                continue  # another Taichi layout, or done already
            setattr(mod, name, memoised(fn))
