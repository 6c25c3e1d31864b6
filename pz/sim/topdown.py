"""A top-down colour picture of a scene (orthographic, from just under the ceiling)."""

from __future__ import annotations

import numpy as np

from .scenes import CEILING, Scene


def topdown_image(scene: Scene, resolution: float = 0.02):
    """(rgb uint8 [H, W, 3], extent (x0, x1, y0, y1) in metres) of the scene seen from above.

    Rays start just below the ceiling; where they start inside a wall (the first hit faces
    down) the pixel is drawn dark grey.
    """
    import open3d as o3d

    lo, hi = scene.mesh.bounds()
    xs = np.arange(lo[0], hi[0], resolution) + resolution / 2
    ys = np.arange(lo[1], hi[1], resolution) + resolution / 2
    gx, gy = np.meshgrid(xs, ys[::-1])  # image rows go from +y (top) to -y
    n = gx.size
    rays = np.zeros((n, 6), np.float32)
    rays[:, 0], rays[:, 1], rays[:, 2], rays[:, 5] = gx.ravel(), gy.ravel(), CEILING - 0.05, -1.0
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(o3d.core.Tensor(scene.mesh.vertices.astype(np.float32)),
                     o3d.core.Tensor(scene.mesh.triangles.astype(np.uint32)))
    hit = rc.cast_rays(o3d.core.Tensor(rays))
    t = hit["t_hit"].numpy()
    prim = hit["primitive_ids"].numpy()
    uv = hit["primitive_uvs"].numpy()
    nz = hit["primitive_normals"].numpy()[:, 2]
    rgb = np.full((n, 3), 0.25, np.float32)
    ok = np.isfinite(t) & (nz > 0)
    if ok.any():
        alb = scene.mesh.albedo(prim[ok], uv[ok, 0], uv[ok, 1])
        height = (CEILING - 0.05 - t[ok])[:, None]
        rgb[ok] = alb * (0.75 + 0.25 * np.clip(height / 2.0, 0, 1))  # taller things a little brighter
    img = np.clip(rgb * 255, 0, 255).astype(np.uint8).reshape(len(ys), len(xs), 3)
    return img, (xs[0] - resolution / 2, xs[-1] + resolution / 2, ys[0] - resolution / 2, ys[-1] + resolution / 2)
