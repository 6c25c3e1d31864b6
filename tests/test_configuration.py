"""The root configuration: printed files load back to the same configuration, a file or --set
reaches every component, bad keys and values are named, and user meshes stand as told."""

import pathlib
import sqlite3
import tomllib

import numpy as np
import pytest
from meshfiles import write_obj

from bench import tables
from bench.config import Config, build, dumps, load, parse_set
from bench.presets import PRESETS, preset_config, resolve
from pz.config import ConfigError
from pz.sim import load_object

SMOKE_ONE = ["--preset", "smoke", "--only", "method=to,scene=studio,object=jug,motion=bb", "--workers", "1", "--quiet"]


@pytest.mark.parametrize("name", [None, *PRESETS])
def test_a_printed_configuration_loads_back_to_the_same_one_and_prints_the_same_text(tmp_path, capsys, name):
    args = [] if name is None else ["--preset", name]
    assert tables.main(args + ["--print-config", "--out", str(tmp_path / "out")]) == 0
    text = capsys.readouterr().out
    f = tmp_path / "printed.toml"
    f.write_text(text)
    again = ["--preset", "smoke" if name != "smoke" else "paper"]  # the file alone decides, whatever the base
    assert tables.main(again + ["--config", str(f), "--print-config"]) == 0
    assert capsys.readouterr().out == text
    expected = preset_config(name or "default")
    loaded = load(f, preset_config(again[1]))
    assert loaded == expected
    assert all(loaded.config_hash(m) == expected.config_hash(m) for m in ("rw", "ris", "to", "paparazzo"))
    assert not (tmp_path / "out").exists()  # printing runs and writes nothing


def test_a_config_file_swaps_the_estimator_and_its_rows_are_stored_under_their_own_hash_beside_their_config(tmp_path):
    f = tmp_path / "smoother.toml"
    f.write_text('[estimator]\nkind = "fixed_lag"\n')
    out = tmp_path / "out"
    assert tables.main(["--all", *SMOKE_ONE, "--out", str(out)]) == 0
    assert tables.main(["--all", *SMOKE_ONE, "--config", str(f), "--out", str(out)]) == 0
    ekf, smoother = preset_config("smoke"), resolve("smoke", f)
    assert smoother.estimator.kind == "fixed_lag" and ekf.config_hash("to") != smoother.config_hash("to")
    with sqlite3.connect(out / "results.sqlite") as c:
        hashes = sorted(h for (h,) in c.execute("SELECT config_hash FROM episodes"))
    assert hashes == sorted([ekf.config_hash("to"), smoother.config_hash("to")])
    saved = tomllib.loads((out / f"config-{smoother.config_hash('to')}.toml").read_text())
    assert saved["estimator"]["kind"] == "fixed_lag" and saved["episode"]["steps"] == 20
    # the saved table is what the hash digests, and loads over the preset to the same hash
    assert load(out / f"config-{smoother.config_hash('to')}.toml", ekf).config_hash("to") == smoother.config_hash("to")
    assert "estimator fixed_lag" in (out / "table1.md").read_text()


@pytest.mark.parametrize("where,text,named", [
    ("file", "[estimator]\nkindd = \"ekf\"\n", ["estimator.kindd", "kind"]),
    ("file", "[estimator]\nkind = \"kalman\"\n", ["kalman", "fixed_lag"]),
    ("file", "[planner]\nhorizon = \"long\"\n", ["planner.horizon", "an integer", "'long'"]),
    ("file", "[design]\nscenes = [\"castle\"]\n", ["design.scenes", "castle", "studio"]),
    ("file", "not = toml = at all\n", ["not valid TOML"]),
    ("set", "mapper.registration.accept.ordinary.fitnes=0.3", ["mapper.registration.accept.ordinary.fitnes",
                                                               "fitness"]),
    ("set", "sim.camera.width=wide", ["sim.camera.width", "an integer", "'wide'"]),
    ("set", "episode.steps=1", ["episode.steps", "at least 2"]),
    ("set", "sim.scene=loft", ["sim.scene", "design.scenes"]),
])
def test_a_bad_key_or_value_exits_2_and_names_it(tmp_path, capsys, where, text, named):
    if where == "file":
        f = tmp_path / "bad.toml"
        f.write_text(text)
        extra = ["--config", str(f)]
    else:
        extra = ["--set", text]
    assert tables.main(["--all", "--preset", "smoke", *extra, "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert all(n in err for n in named), err
    assert not (tmp_path / "out").exists()  # nothing written before the configuration is checked


def test_set_reads_values_as_toml_and_each_override_reaches_its_component():
    assert parse_set("a.b.c=3") == {"a": {"b": {"c": 3}}} and parse_set("k=fixed_lag") == {"k": "fixed_lag"}
    cfg = resolve("smoke", sets=["estimator.kind=fixed_lag", "estimator.gate.rule=calibrated",
                                 "mapper.registration.refine.stages=[[0.02, 0.08]]", "tracking.near_m=1.2",
                                 "random_walk.p_forward=0.5", "sim.depth_noise.enabled=true", "seed=7"])
    assert cfg.estimator.kind == "fixed_lag" and cfg.pipeline_config("to").estimator.gate.rule == "calibrated"
    assert (
        cfg.mapper.registration.refine.stages == ((0.02, 0.08),)
        and cfg.sim_config("studio", "jug", "bb").depth_noise.enabled
    )
    assert (
        cfg.policy_configs("to")["tracking"].near_m == 1.2 and cfg.policy_configs("rw")["random_walk"].p_forward == 0.5
    )
    assert cfg.seed == 7 and cfg.design == preset_config("smoke").design
    with pytest.raises(ConfigError, match="KEY.PATH=VALUE"):
        parse_set("no-equals-sign")


def test_a_y_up_obj_given_up_axis_y_stands_upright_and_its_front_turns_onto_x(tmp_path):
    path = write_obj(tmp_path, "tall", size=(0.3, 0.7, 0.2))  # 0.7 m along the file's y
    f = tmp_path / "mine.toml"
    f.write_text('[objects.tall]\npath = "tall.obj"\nup_axis = "y"\nfront = "-z"\n')
    with pytest.raises(ConfigError, match="front must be one of"):
        load(f)
    f.write_text('[objects.tall]\npath = "tall.obj"\nup_axis = "y"\n\n[design]\nobjects = ["tall", "jug"]\n')
    cfg = load(f)
    sim = cfg.sim_config("studio", "tall", "bb")
    assert pathlib.Path(sim.object) == path and sim.object_mesh.up_axis == "y"  # read beside the config file
    lo, hi = load_object(sim.object, n_gt=2000, options=sim.object_mesh).mesh.bounds()
    assert hi[2] - lo[2] == pytest.approx(0.7) and lo[2] == pytest.approx(0.0)  # its height is its y extent
    lying = load_object(str(path), n_gt=2000)
    assert np.ptp(lying.mesh.vertices[:, 2]) == pytest.approx(0.2)  # z-up by default for OBJ: on its side
    turned = build({"objects": {"tall": {"front": "+y"}}}, cfg)
    lo, hi = load_object(
        str(path), n_gt=2000, options=turned.sim_config("studio", "tall", "bb").object_mesh
    ).mesh.bounds()
    assert (hi - lo)[:2] == pytest.approx([0.2, 0.3])  # stood up it is 0.3 x 0.2; its +y turned onto +x
    printed = tmp_path / "printed.toml"
    printed.write_text(dumps(cfg))
    assert load(printed) == cfg  # the mesh's table and its absolute path print and load back


def test_a_user_mesh_under_a_built_in_name_or_an_unknown_design_name_is_refused():
    with pytest.raises(ConfigError, match="built-in name"):
        Config(objects={"jug": build({"objects": {"mine": {"path": "x.obj"}}}).objects["mine"]})
    with pytest.raises(ConfigError, match=r"\[objects.NAME\]"):
        build({"design": {"objects": ["teapot"]}})


def test_the_path_execution_is_a_named_choice_and_the_paper_preset_follows_paths_blind():
    assert preset_config("paper").planner.execution == "blind"
    assert all(preset_config(n).planner.execution == "keep_in_view" for n in ("smoke", "default", "wide"))
    d = preset_config("default")
    blind = build({"planner": {"execution": "blind"}}, d)
    assert all(blind.config_hash(m) != d.config_hash(m) for m in ("ris", "paparazzo"))  # stored apart
    assert all(blind.config_hash(m) == d.config_hash(m) for m in ("rw", "to"))  # they follow no path
    assert 'execution = "blind"' in dumps(blind) and "paths followed blind" in blind.describe()
    with pytest.raises(ConfigError, match="blind, keep_in_view"):
        build({"planner": {"execution": "peek"}})


@pytest.mark.parametrize("name", ["default", "wide"])
def test_the_reduced_images_detect_the_object_at_the_apparent_size_the_paper_configuration_does(name):
    paper, cfg = preset_config("paper"), preset_config(name)
    per_pixel = paper.mapper.perception.min_points / (paper.sim.camera.width * paper.sim.camera.height)
    pixels = cfg.sim.camera.width * cfg.sim.camera.height
    assert cfg.sim.camera.width < paper.sim.camera.width
    assert abs(cfg.mapper.perception.min_points - per_pixel * pixels) <= 0.5  # the same share, rounded
