"""The mapper end to end on a few frames: the Gaussian model follows registration, runs are
reproducible, keyframes stay bounded, and a capture exports to files other tools read."""

import numpy as np

from pz.export import export_capture
from pz.gsmodel import GaussianModelConfig
from pz.keyframes import KeyframeStore
from pz.mapper import MapperConfig
from tests.test_registration import _run, _sequence

CFG = MapperConfig(gaussians=GaussianModelConfig(iterations=3))


def test_the_model_grows_with_registered_frames_and_runs_are_reproducible():
    frames = _sequence("crate", 5)
    a, steps = _run(frames, CFG)
    b, _ = _run(frames, CFG)
    assert all(s.model is not None for s in steps[1:] if s.T_world_obj is not None)
    assert len(a.model) >= 0.5 * len(a.keyframes[0].uv)  # the first frame's Gaussians, most of them kept
    assert a.model.H_train.shape == (len(a.model), 12)
    for k in a.model.p:
        assert np.array_equal(a.model.p[k], b.model.p[k])
    assert np.array_equal(a.cloud.points, b.cloud.points)


def test_keyframe_store_stays_bounded_and_spans_the_capture():
    store = KeyframeStore(capacity=10)
    for step in range(100):
        store.add(type("K", (), {"step": step})())
    steps = [kf.step for kf in store]
    assert len(store) <= 10
    assert steps[-1] == 99 and steps[0] <= 10 and steps == sorted(steps)


def test_a_capture_exports_cloud_gaussians_and_colmap(tmp_path):
    import open3d as o3d
    import pycolmap

    from render import load_ply

    m, _ = _run(_sequence("crate", 6), CFG)
    paths = export_capture(tmp_path, m)
    pc = o3d.io.read_point_cloud(str(paths["cloud"]))
    assert len(pc.points) == len(m.cloud)
    assert len(load_ply(paths["gaussians"])) == len(m.model)
    rec = pycolmap.Reconstruction(str(paths["colmap"]))
    assert rec.num_images() == len(m.keyframes) and rec.num_points3D() > 0
