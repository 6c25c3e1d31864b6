"""Configuration: strict keys, nested sub-configs, clear errors."""

import pytest

from pz.config import ConfigError, from_mapping, to_dict
from pz.sim import MotionConfig, SimConfig


def test_nested_mapping_builds_the_dataclasses_and_round_trips():
    cfg = from_mapping(SimConfig, {"scene": "loft", "motion": {"kind": "sg", "go_steps": 50,
                                                               "speed_range": [0.02, 0.04]},
                                   "camera": {"width": 256, "height": 256}})
    assert cfg.scene == "loft" and cfg.motion.kind == "sg" and cfg.motion.go_steps == 50
    assert cfg.motion.speed_range == (0.02, 0.04) and cfg.camera.width == 256
    assert from_mapping(SimConfig, to_dict(cfg)) == cfg


def test_unknown_key_names_the_valid_keys():
    with pytest.raises(ConfigError) as err:
        from_mapping(SimConfig, {"motion": {"kind": "bb", "stepsize": 0.1}})
    msg = str(err.value)
    assert "stepsize" in msg and "step_m" in msg and "motion" in msg


def test_unknown_motion_is_a_clear_error():
    with pytest.raises(ConfigError, match="bb"):
        MotionConfig(kind="zigzag")
    with pytest.raises(ConfigError, match="speed_range"):
        MotionConfig(kind="cbb", speed_range=(0.1, 0.05))


def test_defaults_are_the_papers_values():
    cfg = SimConfig()
    assert (cfg.camera.width, cfg.camera.height, cfg.camera.hfov_deg) == (512, 512, 90.0)
    assert cfg.agent.forward_m == 0.15 and cfg.agent.turn_deg == 10.0
    assert cfg.motion.step_m == 0.05 and cfg.motion.turn_deg == 10.0
    assert cfg.init.distance_range == (1.0, 2.5) and cfg.init.lateral_range == (-0.5, 0.5)
