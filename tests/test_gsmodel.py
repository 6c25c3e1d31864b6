"""The object's Gaussian model: SplaTAM's initialisation, densification, keyframe overlap,
optimisation, pruning, and the Fisher rows that follow the Gaussians."""

import dataclasses

import numpy as np
import pytest

from pz.gsmodel import GaussianModel, GaussianModelConfig
from pz.mapper import MapperConfig, ObjectMapper
from tests.test_registration import _sequence


@pytest.fixture(scope="module")
def views():
    """Keyframe views of a few registered frames (every frame kept)."""
    m = ObjectMapper(MapperConfig(gaussian_model=False, keyframe_every=1))
    for obs, _ in _sequence("crate", 4):
        m.step(obs.step, obs.rgb, obs.depth, obs.mask, obs.K, obs.T_world_cam)
    return list(m.keyframes)


def _half(kf):
    """The same view with only the left half of the object's pixels."""
    cut = int(np.median(kf.uv[:, 0]))
    keep = kf.uv[:, 0] < cut
    mask = kf.mask.copy()
    mask[:, cut:] = False
    return dataclasses.replace(kf, mask=mask, uv=kf.uv[keep], points_obj=kf.points_obj[keep], colors=kf.colors[keep])


def test_initialisation_is_one_gaussian_per_valid_pixel(views):
    kf = views[0]
    g = GaussianModel()
    assert g.initialise(kf) == len(kf.uv) == len(g)
    z = kf.depth[kf.uv[:, 1], kf.uv[:, 0]]
    assert np.allclose(np.exp(g.p["log_scales"][:, 0]), z / kf.K[0, 0], rtol=1e-5)
    assert np.allclose(g.p["opacity_logits"], 0.0)  # opacity 0.5
    assert np.allclose(g.p["rgb"], kf.colors) and np.allclose(g.p["means"], kf.points_obj, atol=1e-6)
    assert g.H_train.shape == (len(g), 12)


def test_a_densify_stride_keeps_one_gaussian_per_block_as_wide_as_the_block(views):
    kf = views[0]
    g = GaussianModel(GaussianModelConfig(densify_stride=2))
    on = (kf.uv[:, 0] % 2 == 0) & (kf.uv[:, 1] % 2 == 0)
    assert g.initialise(kf) == on.sum() == len(g)
    assert 0.2 * len(kf.uv) < len(g) < 0.3 * len(kf.uv)  # about a quarter of the pixels (the rim aside)
    z = kf.depth[kf.uv[on, 1], kf.uv[on, 0]]
    assert np.allclose(np.exp(g.p["log_scales"][:, 0]), 2 * z / kf.K[0, 0], rtol=1e-5)
    assert g._densify(kf) <= 0.01 * len(kf.uv)  # the wider Gaussians cover the view they came from
    with pytest.raises(Exception, match="densify_stride"):
        GaussianModelConfig(densify_stride=0)


def test_densify_fills_only_what_the_model_misses(views):
    kf = views[0]
    half = _half(kf)
    g = GaussianModel()
    g.initialise(half)
    n0 = len(g)
    added = g._densify(kf)
    new = {tuple(p) for p in g.p["means"][n0:]}
    missing = [tuple(p) for p in kf.points_obj[kf.uv[:, 0] >= int(np.median(kf.uv[:, 0]))].astype(np.float32)]
    # the pixels the half model did not have, but for its rim's reach (a pixel or two) across the cut
    hits = sum(p in new for p in missing)
    assert hits >= 0.9 * len(missing) and added - hits <= 0.01 * len(kf.uv)
    assert g._densify(kf) <= 0.01 * len(kf.uv)  # now covered: (almost) nothing more


def test_keyframes_overlap_only_where_they_see_the_same_surface(views):
    g = GaussianModel()
    cur = views[-1]
    shifted = dataclasses.replace(views[0], step=-1, points_obj=views[0].points_obj + [0.0, 0.0, 0.3])
    chosen = g.select_keyframes(cur, views[:-1] + [shifted])
    assert [kf.step for kf in chosen[:1]] and all(kf.step != -1 for kf in chosen)
    assert len(chosen) == len(views) - 1  # the nearby earlier views all overlap
    assert g.select_keyframes(cur, [cur]) == []  # never the current frame itself


def test_update_lowers_the_loss(views):
    g = GaussianModel(GaussianModelConfig(iterations=25, fisher=False))
    g.initialise(views[0])
    g.p["rgb"] = np.clip(g.p["rgb"] + np.random.default_rng(0).normal(0, 0.1, g.p["rgb"].shape), 0, 1).astype(
        np.float32
    )
    first = g._iterate(views[0])
    for _ in range(25):
        last = g._iterate(views[0])
    assert last < 0.9 * first


def test_pruning_keeps_parameters_moments_and_fisher_rows_together(views):
    g = GaussianModel(GaussianModelConfig(iterations=2))
    g.initialise(views[0])
    g.update(views[1], views[:1])
    n = len(g)
    assert g.H_train.shape == (n, 12) and (g.H_train >= 0).all() and g.H_train.sum() > 0
    g.p["opacity_logits"][:5] = -20.0  # transparent
    g.p["log_scales"][5:8] = np.log(1.0)  # oversized
    marker = g.p["means"][8:].copy()
    fish = g.H_train[8:].copy()
    m_means = g.adam.m["means"][8:].copy()
    assert g._prune() == 8
    assert len(g) == n - 8 == len(g.H_train) == len(g.adam.m["means"]) == len(g.adam.v["rgb"])
    assert np.array_equal(g.p["means"], marker) and np.array_equal(g.H_train, fish)
    assert np.array_equal(g.adam.m["means"], m_means)


def test_fisher_state_grows_with_each_view(views):
    g = GaussianModel(GaussianModelConfig(iterations=0))
    g.initialise(views[0])
    g.update(views[1], [])
    h1 = g.H_train.sum()
    g.update(views[2], [])
    assert g.H_train.sum() > h1 > 0
