"""bench.difficulty: what makes an episode easy, measured without a method."""

import pytest

from bench.difficulty import _main, motion_row, object_row
from pz.config import ConfigError
from pz.sim import SimConfig


def test_tracking_onlys_ring_sees_the_crates_visible_surface_one_view_a_part_and_the_ceiling_is_below_100():
    r = object_row("crate", SimConfig().camera.height_m, samples=5000)
    assert r["to_ring"] > 99.0
    assert 20.0 < r["one_view"] < 60.0
    # the crate's underside (0.28 of its 1.6 m2 outer surface) can never be seen
    assert 75.0 < r["ceiling"] < 90.0


def test_forward_and_backward_never_turns_the_object_and_bouncing_ball_does():
    fb = motion_row("studio", "fb", ["crate"], steps=300, seeds=1, sim=SimConfig())
    bb = motion_row("studio", "bb", ["crate"], steps=300, seeds=1, sim=SimConfig())
    assert fb["turn_deg"] == 0.0 and fb["bounces"] >= 1
    assert bb["bounces"] >= 1 and bb["turn_deg"] > 0.0


def test_an_unknown_motion_is_a_config_error():
    with pytest.raises(ConfigError, match="unknown motion"):
        _main(["--motions", "zigzag", "--objects", "crate", "--scenes", "studio"])
