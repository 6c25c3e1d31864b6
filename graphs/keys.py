"""Factor-graph keys, the gtsam way: X(k) the object's pose at step k, W(k) its body twist."""

from gtsam.symbol_shorthand import W, X

__all__ = ["X", "W"]
