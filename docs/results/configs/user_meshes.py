"""Writes two meshes that are not among the benchmark's objects, for the user-mesh check of
docs/results/2026-12-25-reacquisition-bounds.md: a bar stool (round seat, three legs, a back on
one side) and a hand cart (a box on four wheels with a push handle at the back), as PLY files
with vertex colours, z up, in metres.

    python docs/results/configs/user_meshes.py out/meshes
"""

import pathlib
import sys

import numpy as np
import open3d as o3d


def _part(mesh, colour, at):
    mesh.translate(at)
    mesh.paint_uniform_color(colour)
    return mesh


def stool():
    red, steel = (0.70, 0.12, 0.10), (0.55, 0.56, 0.58)
    parts = [_part(o3d.geometry.TriangleMesh.create_cylinder(0.2, 0.05, 40), red, (0, 0, 0.475))]
    for a in (0.0, 2.1, 4.2):  # three legs, unevenly spaced so that no turn maps the stool onto itself
        leg = o3d.geometry.TriangleMesh.create_cylinder(0.025, 0.45, 12)
        parts.append(_part(leg, steel, (0.15 * np.cos(a), 0.15 * np.sin(a), 0.225)))
    parts.append(_part(o3d.geometry.TriangleMesh.create_box(0.04, 0.30, 0.35), red, (-0.20, -0.15, 0.50)))
    return parts


def cart():
    blue, black, grey = (0.15, 0.30, 0.70), (0.08, 0.08, 0.08), (0.60, 0.60, 0.60)
    parts = [_part(o3d.geometry.TriangleMesh.create_box(0.60, 0.40, 0.30), blue, (-0.30, -0.20, 0.10))]
    for x, y in ((-0.22, -0.22), (-0.22, 0.22), (0.22, -0.22), (0.22, 0.22)):
        wheel = o3d.geometry.TriangleMesh.create_cylinder(0.06, 0.04, 20)
        wheel.rotate(wheel.get_rotation_matrix_from_xyz((np.pi / 2, 0, 0)), center=(0, 0, 0))
        parts.append(_part(wheel, black, (x, y, 0.06)))
    for y in (-0.17, 0.17):  # the push handle's two posts at the back (-x) and its bar
        parts.append(_part(o3d.geometry.TriangleMesh.create_box(0.03, 0.03, 0.50), grey, (-0.33, y - 0.015, 0.40)))
    parts.append(_part(o3d.geometry.TriangleMesh.create_box(0.03, 0.37, 0.03), grey, (-0.33, -0.185, 0.87)))
    return parts


def write(folder: pathlib.Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name, parts in (("stool", stool()), ("cart", cart())):
        mesh = parts[0]
        for p in parts[1:]:
            mesh += p
        mesh.compute_vertex_normals()
        o3d.io.write_triangle_mesh(str(folder / f"{name}.ply"), mesh)
        print(folder / f"{name}.ply")


if __name__ == "__main__":
    write(pathlib.Path(sys.argv[1] if len(sys.argv) > 1 else "out/meshes"))
