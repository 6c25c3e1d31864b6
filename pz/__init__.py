"""Paparazzo: active 3D mapping of a moving rigid object with an RGB-D agent.

Pose convention everywhere: a 4x4 float64 matrix ``T_a_b`` maps points of frame b
into frame a (``p_a = T_a_b @ p_b``). The world is z-up with the floor at z = 0.
"""

__version__ = "0.1.0"
