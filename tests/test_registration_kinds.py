"""The registration's variants by name: the oracle places every detected frame at its true pose
(and says so in every table), the paper's registration runs its two stages on every frame and
merges what converged, and each kind has its own config hash."""

import dataclasses

import numpy as np
import pytest

from bench.presets import resolve
from bench.runner import Task, episode
from bench.store import EpisodeKey
from bench.tables import build_tables, to_csv, to_markdown
from pz.config import ConfigError
from pz.geometry import pose_error
from pz.mapper import MapperConfig, ObjectMapper
from pz.registration import RegistrationConfig
from tests.test_acceptance import FIRST, NEAR, K


def _episode(kind: str, motion: str = "bb"):
    cfg = resolve("smoke", sets=[f"mapper.registration.kind={kind}"])
    key = EpisodeKey(method="to", scene="studio", object="jug", motion=motion, run=0,
                     config_hash=cfg.config_hash("to"))
    return cfg, episode(cfg, Task(key=key, seed=cfg.seed))[0]


def test_the_oracle_measures_every_detected_frame_at_its_true_pose():
    _, r = _episode("oracle", "sg")
    m = r.summary()
    assert m["detected"] >= 10 and m["measured"] == m["detected"] - 1  # every one after the first
    assert m["meas_rmse_mm"] < 1e-6 and m["meas_rmse_deg"] < 1e-6  # against the truth (aligned at the first)


def test_the_oracle_refuses_to_run_without_the_truth():
    m = ObjectMapper(MapperConfig(gaussian_model=False, registration=RegistrationConfig(kind="oracle")))
    rgb, depth, mask, T, _ = FIRST
    with pytest.raises(ValueError, match="true pose"):
        m.step(0, rgb, depth, mask, K, T)


def test_an_unknown_kind_is_refused_with_the_valid_ones():
    with pytest.raises(ConfigError, match="guided.*paper.*oracle"):
        RegistrationConfig(kind="magic")


def test_each_kind_has_its_own_config_hash_and_the_oracle_is_labelled_in_every_table():
    cfgs = {k: resolve("smoke", sets=[f"mapper.registration.kind={k}"]) for k in ("guided", "paper", "oracle")}
    assert resolve("smoke").config_hash("ris") == cfgs["guided"].config_hash("ris")  # guided is the default
    assert len({c.config_hash("ris") for c in cfgs.values()}) == 3
    oracle = cfgs["oracle"]
    assert oracle.label("ris") == "RIS [oracle]" and cfgs["guided"].label("ris") == "RIS"
    assert "ORACLE registration" in oracle.describe() and "ORACLE" not in cfgs["guided"].describe()
    t = build_tables([], oracle, which=("1",))[0]
    assert "| RIS [oracle] |" in to_markdown(t) and ",ris,RIS [oracle]," in to_csv(t)


def test_the_papers_registration_merges_a_view_it_aligns_from_the_coarse_stage_or_the_guess():
    """From a guess 4 cm and 5 deg off, a view 30 deg round from the first ends within 1 cm and 2
    deg of the truth (the prism is static, so its true pose is O's)."""
    cfg = MapperConfig(gaussian_model=False, registration=RegistrationConfig(kind="paper"))
    m = ObjectMapper(cfg)
    rgb, depth, mask, T, _ = FIRST
    m.step(0, rgb, depth, mask, K, T)
    off = m.T_world_origin.copy()
    c, s = np.cos(np.radians(5)), np.sin(np.radians(5))
    off[:3, :3] = off[:3, :3] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    off[:3, 3] += [0.04, 0.0, 0.0]
    rgb, depth, mask, T, _ = NEAR
    st = m.step(1, rgb, depth, mask, K, T, T_world_obj_pred=off)
    assert st.T_world_obj is not None, st.registration.decision.detail
    assert st.registration.decision.source in ("coarse", "guess")
    deg, mm = pose_error(st.T_world_obj, m.T_world_origin)
    assert deg < 2.0 and mm < 10.0


def test_the_oracle_folder_and_report_never_pass_for_a_methods():
    from bench.cli import out_folder

    oracle = resolve("smoke", sets=["mapper.registration.kind=oracle"])
    args = type("A", (), {"out": None, "preset": "smoke"})()
    assert str(out_folder(args, oracle)).endswith("smoke-oracle")
    assert str(out_folder(args, dataclasses.replace(oracle, mapper=MapperConfig()))).endswith("smoke")


def test_the_paper_preset_runs_the_papers_registration_and_the_others_this_projects():
    from bench.presets import PRESETS, preset_config

    assert preset_config("paper").mapper.registration.kind == "paper"
    assert all(preset_config(n).mapper.registration.kind == "guided" for n in PRESETS if n != "paper")


def test_the_oracle_hash_ignores_what_the_oracle_never_reads():
    from bench.gap import oracle_twin

    a = resolve("smoke")
    b = resolve("smoke", sets=["mapper.recovery=hypotheses", "mapper.recover_every=3"])
    assert a.config_hash("to") != b.config_hash("to")
    assert oracle_twin(a).config_hash("to") == oracle_twin(b).config_hash("to")
    c = resolve("smoke", sets=["mapper.cloud_voxel=0.02"])  # P's voxel: the oracle's P too
    assert oracle_twin(c).config_hash("to") != oracle_twin(a).config_hash("to")
