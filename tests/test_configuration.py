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
    ("set", "episode.steps=1", ["episode.steps", ">= 2"]),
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


# -- every value's domain, declared once beside its field (pz.config.Domain)

def _numeric_keys():
    """(key, default) of every numeric key of the configuration, lists of numbers included."""
    from bench.keys import rows

    def numeric(v):
        return isinstance(v, (int, float)) and not isinstance(v, bool) or (
            isinstance(v, tuple) and v and all(numeric(x) for x in v))

    out = []
    for key, *_ in rows():
        v = Config()
        for part in key.split("."):
            v = getattr(v, part)
        if numeric(v):
            out.append((key, v))
    return out


def _with_first(v, x):
    """``v`` (a number or nested tuples of them) with its first number replaced by ``x``."""
    if isinstance(v, tuple):
        return [_with_first(v[0], x), *[list(e) if isinstance(e, tuple) else e for e in v[1:]]]
    return x


def _toml(v) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(_toml(e) for e in v) + "]"
    return {float("inf"): "inf"}.get(v, "nan" if v != v else repr(v))


@pytest.mark.parametrize("bad", ["nan", "inf"])
def test_nan_and_inf_are_refused_for_every_numeric_key_and_the_error_names_the_key(bad):
    keys = _numeric_keys()
    assert len(keys) > 150  # every numeric key of the tree, not a sample
    for key, default in keys:
        value = _with_first(default, float(bad))
        with pytest.raises(ConfigError) as err:
            build(parse_set(f"{key}={_toml(value)}"))
        assert key.rsplit(".", 1)[-1] in str(err.value), (key, str(err.value))


@pytest.mark.parametrize("item, named", [
    ("episode.tau=inf", "episode.tau must be in (0, 0.1], got inf"),
    ("episode.tau=0.5", "episode.tau must be in (0, 0.1], got 0.5"),
    ("mapper.registration.accept.ordinary.rmse=-1", "mapper.registration.accept.ordinary.rmse must be >= 0"),
    ("mapper.registration.accept.strict.rmse=nan", "mapper.registration.accept.strict.rmse must be >= 0, got nan"),
    ("estimator.gate.tau_u=-1", "estimator.gate.tau_u must be > 0, got -1"),
    ("planner.w_eig=nan", "planner.w_eig must be >= 0, got nan"),
    ("planner.w_sync=nan", "planner.w_sync must be >= 0, got nan"),
    ("sim.agent.radius=-1", "sim.agent.radius must be > 0"),
    ("sim.agent.forward_m=0", "sim.agent.forward_m must be > 0"),
    ("sim.camera.width=100000", "sim.camera.width must be in [2, 4096]"),
    ("seed=-1", "seed must be >= 0"),
    ("mapper.cloud_voxel=0", "mapper.cloud_voxel must be in [0.001, 0.1]"),
    ("mapper.registration.threads=-1", "mapper.registration.threads must be >= 1"),
    ("sim.init.max_tries=0", "sim.init.max_tries must be >= 1"),
    ("sim.init.distance_range=[2.5, 1.0]", "sim.init.distance_range must be ordered"),
    ("mapper.registration.refine.stages=[[0.02, -0.08]]", "mapper.registration.refine.stages[0][1] must be > 0"),
])
def test_a_value_outside_its_domain_is_refused_naming_the_key_and_its_range(item, named):
    with pytest.raises(ConfigError) as err:
        build(parse_set(item), resolve("default"))
    assert named in str(err.value)


def test_a_value_outside_its_domain_is_refused_in_python_too_and_a_weightless_planner_is_refused():
    from graphs import GateConfig
    from pz.config import DomainError
    from pz.planning import PlannerConfig

    with pytest.raises(DomainError, match=r"GateConfig\.tau_u must be > 0, got -1"):
        GateConfig(tau_u=-1.0)
    with pytest.raises(ConfigError, match="w_eig and w_sync cannot both be 0"):
        PlannerConfig(w_eig=0.0, w_sync=0.0)
    assert GateConfig(tau_u=0.2).tau_u == 0.2


def test_the_captions_name_tau_the_gates_bounds_and_the_planners_weights():
    text = resolve("default", sets=["episode.tau=0.02", "estimator.gate.tau_u=0.3", "planner.w_eig=0.5"]).describe()
    assert "tau = 2 cm" in text and "U <= 0.3" in text and "w_eig 0.5" in text


def test_the_table_of_every_key_in_docs_configuration_is_the_one_the_dataclasses_give():
    from bench.keys import PAGE, page_block, rows, table

    assert page_block(PAGE.read_text()) == table(), "run python -m bench.keys"
    assert all(ok for _, _, ok, _ in rows()) and all(note for _, _, _, note in rows())  # every key explained


@pytest.mark.parametrize("mesh", ["missing", "nan", "huge"])
def test_a_bad_user_mesh_is_refused_before_anything_is_written(tmp_path, capsys, mesh):
    """A user mesh that is missing, holds NaN vertices or is 100 times too large: exit 2 naming the
    file, and the output folder is never created (no store, no lock, no configuration file)."""
    f = tmp_path / "thing.obj"
    if mesh != "missing":
        verts = np.array([[0, 0, 0], [0.4, 0, 0], [0.4, 0.4, 0], [0, 0.4, 0], [0.2, 0.2, 0.5]], float)
        if mesh == "nan":
            verts[4, 2] = np.nan
        faces = [[0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4], [0, 2, 1], [0, 3, 2]]
        f.write_text("".join(f"v {a} {b} {c}\n" for a, b, c in verts * (100 if mesh == "huge" else 1))
                     + "".join(f"f {i + 1} {j + 1} {k + 1}\n" for i, j, k in faces))
    cfg = tmp_path / "c.toml"
    cfg.write_text(f'[objects.thing]\npath = "{f}"\n[design]\nscenes = ["studio"]\nobjects = ["thing"]\n')
    out = tmp_path / "out"
    assert tables.main(["--preset", "smoke", "--config", str(cfg), "--only", "method=to,motion=bb", "--workers", "1",
                        "--quiet", "--out", str(out)]) == 2
    assert "thing.obj" in capsys.readouterr().err and not out.exists()


def test_a_start_that_cannot_be_placed_is_refused_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "out"
    assert tables.main([*SMOKE_ONE, "--set", "sim.init.distance_range=[40.0, 50.0]", "--out", str(out)]) == 2
    assert "could not place" in capsys.readouterr().err and not out.exists()
