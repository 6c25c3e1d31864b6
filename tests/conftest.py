import numpy as np
import pytest

from pz.sim import textures as tx
from pz.sim.mesh import MeshBuilder
from pz.sim.occupancy import occupancy_from_mesh
from pz.sim.scenes import Scene


def floor_scene(half: float = 6.0, obstacle=None, flat: bool = False) -> Scene:
    """A bare textured floor [-half, half]^2 at z = 0 (a slab), optionally with one box obstacle.

    ``flat``: one uniform colour instead of tiles.
    """
    mb = MeshBuilder(64)
    tex = np.full((64, 64, 3), 150, np.uint8) if flat else tx.tiles([0.8, 0.8, 0.8], [0.3, 0.3, 0.3], size=64)
    m = mb.material("floor", tex)
    mb.box((-half, -half, -0.1), (half, half, 0.0), m, uv_scale=1.0)
    if obstacle is not None:
        lo, hi = obstacle
        mb.box(lo, hi, m)
    mesh = mb.build()
    return Scene(
        name="floor",
        description="test floor",
        mesh=mesh,
        occupancy=occupancy_from_mesh(mesh),
        floor_area=(2 * half) ** 2,
    )


@pytest.fixture(scope="session")
def plane_scene():
    return floor_scene()


def stored_episodes(db) -> int:
    """Rows in a results store, read without locking it; 0 while it does not exist or is mid-creation."""
    import sqlite3

    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as c:
            return c.execute("SELECT COUNT(*) FROM episodes").fetchone()[0]
    except sqlite3.Error:
        return 0
