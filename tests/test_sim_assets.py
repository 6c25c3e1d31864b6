"""Scenes, objects, ground truth and user meshes."""

import numpy as np
import pytest
from conftest import floor_scene
from meshfiles import write_glb, write_obj, write_ply

from pz.config import ConfigError
from pz.sim import SCENES, MeshLoadError, SimConfig, World, load_mesh, load_object, load_scene
from pz.sim.mesh import MeshBuilder
from pz.sim.objects import OBJECTS, ground_truth_samples


def test_six_builtin_scenes_have_plausible_floors_and_occupancy():
    assert len(SCENES) == 6
    widths = {}
    for name in SCENES:
        s = load_scene(name)
        assert 30.0 <= s.floor_area <= 200.0, name
        occ = s.occupancy
        assert occ.resolution == pytest.approx(0.05)
        free = occ.free_area()
        assert 0.4 * s.floor_area < free < s.floor_area, name  # furniture and walls take the rest
        widths[name] = float(occ.clearance().max())
    # at least one narrow scene and one open one: largest free disc radius
    assert min(widths.values()) < 1.0 and max(widths.values()) > 2.0


def test_occupancy_marks_obstacles_and_outside_and_frees_the_floor():
    s = floor_scene(half=2.0, obstacle=((0.52, 0.5, 0.002), (1.0, 1.2, 0.7)))  # cells are 5 cm from -2.05
    occ = s.occupancy
    cell = lambda x, y: tuple(occ.cell_of(np.array([[x, y]]))[0])  # noqa: E731
    occupied = lambda x, y: bool(occ.is_occupied_cell(np.array([cell(x, y)[0]]), np.array([cell(x, y)[1]]))[0])  # noqa: E731
    assert occupied(0.75, 0.85)  # under / inside the box
    assert not occupied(-1.0, -1.0)  # open floor
    assert occupied(3.0, 0.0)  # beyond the floor's edge
    assert occupied(0.505, 0.9)  # cell [0.50, 0.55]: the box covers only part of it
    assert not occupied(0.49, 0.9)  # cell [0.45, 0.50]: the box does not reach it


def test_a_ray_starting_inside_a_closed_solid_counts_as_occupied():
    # a tall block reaching above the band top: the downward ray starts inside it
    s = floor_scene(half=2.0, obstacle=((-0.5, -0.5, 0.002), (0.5, 0.5, 2.5)))
    ix, iy = s.occupancy.cell_of(np.array([[0.0, 0.0]]))[0]
    assert s.occupancy.is_occupied_cell(np.array([ix]), np.array([iy]))[0]


def test_four_builtin_objects_differ_and_are_sized_as_specified():
    assert len(OBJECTS) == 4
    colours = []
    for name in OBJECTS:
        o = load_object(name)
        assert 0.3 <= o.size.max() <= 1.0 and o.size.min() >= 0.2, name
        assert len(o.gt_points) >= 50_000 and o.gt_points.shape == o.gt_colors.shape
        colours.append(o.gt_colors.mean(0))
    colours = np.array(colours)
    gaps = np.linalg.norm(colours[:, None] - colours[None], axis=-1)
    assert gaps[np.triu_indices(4, 1)].min() > 0.1  # clearly different mean colours


def _box_object():
    mb = MeshBuilder(64)
    m = mb.material("grey", np.full((64, 64, 3), 128, np.uint8))
    mb.box((-0.3, -0.2, 0.0), (0.3, 0.2, 0.5), m)
    return mb.build()


def _assert_faces_share_samples_by_area(pts, faces):
    """``faces``: (mask of the samples on a face, its area) per face; a chi-square test at 0.999."""
    from scipy.stats import chi2

    counts = np.array([on.sum() for on, _ in faces])
    areas = np.array([a for _, a in faces])
    assert counts.sum() == pytest.approx(len(pts), abs=50)  # edges may count twice
    expected = len(pts) * areas / areas.sum()
    stat = float(((counts - expected) ** 2 / expected).sum())
    assert stat < chi2.ppf(0.999, df=len(faces) - 1)


def _box_sides(pts):
    """The box object's top and four sides: (mask, area) each."""
    return [(pts[:, 2] > 0.5 - 1e-6, 0.6 * 0.4), (pts[:, 0] < -0.3 + 1e-6, 0.5 * 0.4),
            (pts[:, 0] > 0.3 - 1e-6, 0.5 * 0.4), (pts[:, 1] < -0.2 + 1e-6, 0.5 * 0.6),
            (pts[:, 1] > 0.2 - 1e-6, 0.5 * 0.6)]


def test_visible_ground_truth_leaves_out_the_underside_and_is_uniform_by_area():
    pts, _ = ground_truth_samples(_box_object(), 60_000, seed=1, ground_truth="visible")
    assert len(pts) == 60_000
    # no sample on the bottom face resting on the floor
    assert not ((pts[:, 2] < 1e-6) & (np.abs(pts[:, 0]) < 0.29) & (np.abs(pts[:, 1]) < 0.19)).any()
    _assert_faces_share_samples_by_area(pts, _box_sides(pts))  # the five visible faces


def test_outer_ground_truth_keeps_the_underside_and_is_uniform_by_area():
    pts, _ = ground_truth_samples(_box_object(), 60_000, seed=1, ground_truth="outer")
    assert len(pts) == 60_000
    _assert_faces_share_samples_by_area(pts, [(pts[:, 2] < 1e-6, 0.6 * 0.4), *_box_sides(pts)])  # all six faces


def test_ground_truth_of_builtin_objects_keeps_the_underside_only_in_the_outer_kind():
    for name in OBJECTS:
        visible, outer = load_object(name, ground_truth="visible"), load_object(name, ground_truth="outer")
        assert visible.ground_truth == "visible" and outer.ground_truth == "outer"
        # visible: points at floor height can only be on vertical faces' bottom edges, a tiny share
        assert (visible.gt_points[:, 2] < 1e-4).mean() < 1e-3, name
        # outer: every built-in object is closed underneath, and the underside holds at least its area's share of
        # the whole mesh (the outer surface is the mesh less its buried faces), less 4 binomial sigma
        m = outer.mesh
        down = m.triangle_areas[(m.face_normals[:, 2] < -0.99) & (m.vertices[m.triangles][:, :, 2].max(1) < 1e-4)].sum()
        p, n = down / m.triangle_areas.sum(), len(outer.gt_points)
        assert p > 0.05, name
        assert (outer.gt_points[:, 2] < 1e-4).mean() > p - 4 * np.sqrt(p * (1 - p) / n), name


def test_an_unknown_ground_truth_is_a_config_error_that_lists_the_kinds():
    with pytest.raises(ConfigError, match="outer, visible"):
        load_object("crate", ground_truth="seen")
    with pytest.raises(ConfigError, match="outer, visible"):
        SimConfig(ground_truth="seen")


@pytest.mark.parametrize("writer", [write_obj, write_glb, write_ply])
def test_user_mesh_files_load_with_their_texture_or_colours(tmp_path, writer):
    path = writer(tmp_path)
    mesh = load_mesh(path)
    assert len(mesh.triangles) == 12
    lo, hi = mesh.bounds()
    assert np.allclose(lo, [-0.25, -0.2, 0.0], atol=1e-6) and np.allclose(hi, [0.25, 0.2, 0.3], atol=1e-6)
    # face 0, second triangle has corners uv (0,0) (1,1) (0,1): bary (0.5, 0.4) is uv (0.5, 0.9)
    c = mesh.albedo(np.array([1]), np.array([0.5], np.float32), np.array([0.4], np.float32))[0]
    if writer is write_ply:
        assert np.allclose(c, [0, 200 / 255, 0], atol=1 / 255)
    else:
        assert np.allclose(c, [1, 0, 0], atol=1 / 255)  # v = 0.9 is near the image's top: red
        c = mesh.albedo(np.array([0]), np.array([0.4], np.float32), np.array([0.1], np.float32))[0]
        assert np.allclose(c, [0, 0, 1], atol=1 / 255)


def test_user_object_and_user_scene_run_in_a_world(tmp_path):
    obj = load_object(str(write_obj(tmp_path)), n_gt=50_000)
    assert len(obj.gt_points) == 50_000
    # a user scene: a big flat floor exported as PLY
    floor = tmp_path / "room.ply"
    s = 4.0
    floor.write_text("\n".join(["ply", "format ascii 1.0", "element vertex 4", "property float x", "property float y",
                                "property float z", "element face 2", "property list uchar int vertex_indices",
                                "end_header", f"{-s} {-s} 0", f"{s} {-s} 0", f"{s} {s} 0", f"{-s} {s} 0",
                                "3 0 1 2", "3 0 2 3"]) + "\n")
    scene = load_scene(str(floor))
    assert scene.floor_area == pytest.approx(64.0)
    from pz.sim import CameraConfig

    w = World(SimConfig(camera=CameraConfig(width=48, height=48)), scene=scene, target=obj)
    obs = w.reset(0)
    assert obs.mask.any()


def test_missing_and_malformed_mesh_files_give_errors_naming_the_file(tmp_path):
    missing = tmp_path / "nope.obj"
    with pytest.raises(MeshLoadError, match="nope.obj"):
        load_mesh(missing)
    bad = tmp_path / "broken.ply"
    bad.write_bytes(b"ply\nformat ascii 1.0\nelement vertex 3\nthis is not a ply file\x00\x01")
    with pytest.raises(MeshLoadError, match="broken.ply"):
        load_mesh(bad)
    junk = tmp_path / "junk.obj"
    junk.write_text("hello world\nf 1 2 3\n")
    with pytest.raises(MeshLoadError, match="junk.obj"):
        load_mesh(junk)
    with pytest.raises(MeshLoadError, match="model.fbx"):
        (tmp_path / "model.fbx").write_text("x")
        load_mesh(tmp_path / "model.fbx")
    with pytest.raises(MeshLoadError, match="nope.obj"):
        load_object(str(missing))


def test_unknown_names_are_errors_that_list_the_valid_ones():
    with pytest.raises(ConfigError, match="apartment"):
        load_scene("castle")
    with pytest.raises(ConfigError, match="crate"):
        load_object("teapot")
