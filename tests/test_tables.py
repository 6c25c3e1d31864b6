"""bench.tables: resumable after a kill, exact tables from the store, clear errors on bad input."""

import dataclasses
import os
import signal
import sqlite3
import subprocess
import sys
import time

import numpy as np
import pytest

from bench.config import build
from bench.presets import METHODS, PRESETS, narrow, preset_config
from bench.runner import plan, run
from bench.store import EpisodeKey, EpisodeRow, ResultsStore
from bench.tables import build_tables, main, parse_reconstruction, selection, to_csv, to_latex, to_markdown
from pz.config import ConfigError
from tests.conftest import stored_episodes as _count


def preset(name, scenes=None, objects=None, motions=None, runs=None):
    return narrow(preset_config(name), scenes, objects, motions, runs)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SMALL = [
    "--preset",
    "smoke",
    "--scenes",
    "studio",
    "--objects",
    "jug",
    "--motions",
    "bb,sg",
    "--methods",
    "rw,to",
    "--workers",
    "1",
    "--quiet",
]


def _tables(args, out, **kw):
    return subprocess.Popen([sys.executable, "-m", "bench.tables", "--all", *args, "--out", str(out)], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _outputs(out) -> dict:
    return {f: (out / f).read_text() for f in sorted(os.listdir(out)) if f.split(".")[-1] in ("md", "csv", "tex")}


def test_a_run_killed_mid_way_and_run_again_gives_the_same_tables_without_duplicates(tmp_path):
    total = len(plan(preset("smoke", "studio", "jug", "bb,sg"), ("rw", "to")))
    whole = _tables(SMALL, tmp_path / "whole")
    assert whole.wait(timeout=600) == 0, whole.stderr.read()[-2000:]

    cut = tmp_path / "cut"
    p = _tables(SMALL, cut, start_new_session=True)
    deadline = time.time() + 600
    while _count(cut / "results.sqlite") < 1 and p.poll() is None and time.time() < deadline:
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGKILL)  # the whole job, as a crash or a closed terminal would
    p.wait(timeout=60)
    stored = _count(cut / "results.sqlite")
    assert 1 <= stored < total, f"the kill should land mid-run ({stored} of {total} stored)"

    again = _tables(SMALL, cut)
    assert again.wait(timeout=600) == 0, again.stderr.read()[-2000:]
    assert f"ran {total - stored} episodes" in again.stderr.read()
    assert _count(cut / "results.sqlite") == total
    with sqlite3.connect(cut / "results.sqlite") as c:
        keys = c.execute("SELECT method, scene, object, motion, run, preset FROM episodes").fetchall()
    assert len(keys) == len(set(keys)) == total
    assert _outputs(cut) == _outputs(tmp_path / "whole")
    assert (cut / "coverage_vs_step.png").stat().st_size > 0


@pytest.mark.parametrize("flag,value,valid", [
    ("--preset", "tiny", "smoke, default, wide, paper"),
    ("--scenes", "studio,kitchen", "studio, loft"),
    ("--objects", "teapot", "jug, robot"),  # narrowing picks among the design's objects
    ("--motions", "zigzag", "bb, sg"),
    ("--methods", "greedy", "rw, ris, to, paparazzo"),
])
def test_an_unknown_name_is_an_error_that_lists_the_valid_ones(tmp_path, capsys, flag, value, valid):
    args = ["--all", "--preset", "smoke", "--out", str(tmp_path), flag, value]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert repr(value.split(",")[-1]) in err and valid in err
    assert not (tmp_path / "results.sqlite").exists() or _count(tmp_path / "results.sqlite") == 0


def test_a_corrupt_results_file_is_reported_and_left_as_it_is(tmp_path, capsys):
    db = tmp_path / "results.sqlite"
    junk = b"SQLite format 3\x00" + os.urandom(3000)
    db.write_bytes(junk)
    assert main(["--all", "--preset", "smoke", "--out", str(tmp_path), "--quiet"]) == 2
    assert "results.sqlite" in capsys.readouterr().err
    assert db.read_bytes() == junk


def test_rows_of_another_configuration_are_kept_beside_this_ones_and_left_out_of_its_tables(tmp_path):
    p = preset("smoke", "studio", "jug", "bb")
    key = EpisodeKey(method="rw", scene="studio", object="jug", motion="bb", run=0, config_hash="another-config")
    with ResultsStore(tmp_path / "r.sqlite") as s:
        s.put(key, {"coverage": 1.0, "completeness_cm": 1.0, "auc": 0.1}, [1.0] * p.episode.steps, "v0", "smoke")
        assert run(p, ("rw",), s, workers=1, progress=False) == 1
        assert sorted(r.config_hash for r in s.rows()) == sorted(["another-config", p.config_hash("rw")])
        assert [r.config_hash for r in selection(s.rows(), p)] == [p.config_hash("rw")]
    assert (tmp_path / f"config-{p.config_hash('rw')}.toml").exists()


def _row(method, scene, obj, motion, cov, comp, auc, run=0, preset="smoke"):
    h = preset_config(preset).config_hash(method)
    return EpisodeRow(key=EpisodeKey(method=method, scene=scene, object=obj, motion=motion, run=run, config_hash=h),
                      preset=preset, metrics={"coverage": cov, "completeness_cm": comp, "auc": auc}, curve=[cov] * 20,
                      code_version="v", written=0.0)


def test_tables_average_the_stored_episodes_and_leave_cells_without_episodes_empty():
    p = preset("smoke", motions="bb,sg")
    rows = [_row("to", "studio", "jug", "bb", 80.0, 1.0, 0.7), _row("to", "loft", "jug", "bb", 60.0, 2.0, 0.5),
            _row("rw", "studio", "jug", "bb", 40.0, 3.0, 0.3), _row("to", "studio", "robot", "sg", 50.0, 1.5, 0.4)]
    t1, t2, ts = build_tables(rows, p)
    c = t1.cells[("bb", "to", "Average")]
    assert (c.coverage, c.completeness_cm, c.auc, c.episodes) == (70.0, 1.5, pytest.approx(0.6), 2)
    assert t1.cells[("bb", "to", "studio")].coverage == 80.0
    assert t2.cells[("bb", "to", "jug")].coverage == 70.0
    assert t1.cells[("bb", "ris", "studio")] is None and t1.cells[("bb", "paparazzo", "Average")] is None
    assert ts.cells[("sg", "to", "robot")].coverage == 50.0 and ts.cells[("sg", "rw", "Average")] is None
    md = to_markdown(t1)
    assert "| BB | RIS | – / – / – |" in md and "| BB | TO | 80.00 / 1.00 / 0.70 |" in md
    assert "smoke: " in t1.caption
    assert ",ris,RIS,studio,,,,0" in to_csv(t1).replace("\r", "")
    tex = to_latex(t1)
    assert r"\textbf{80.00}" in tex and r"\textbf{40.00}" not in tex  # TO beats RW in studio, BB
    assert [m for _, m in t1.rows[:4]] == list(METHODS)


def test_every_preset_names_only_known_scenes_objects_and_motions():
    for name in PRESETS:
        p = preset_config(name)
        d = p.design
        assert preset(name, d.scenes, d.objects, d.motions) == p
        pairs = p.scene_objects()
        assert {s for s, _ in pairs} == set(d.scenes) and {o for _, o in pairs} == set(d.objects)
        assert len({t.key for t in plan(p, tuple(METHODS))}) == 4 * len(pairs) * len(d.motions) * d.runs


def test_the_default_preset_runs_a_balanced_half_of_the_wide_presets_episodes_with_the_same_configuration():
    from collections import Counter
    from itertools import combinations

    d, w = preset_config("default"), preset_config("wide")
    pairs = d.scene_objects()
    assert len(pairs) == len(w.scene_objects()) // 2 and set(pairs) < set(w.scene_objects())
    assert set(Counter(s for s, _ in pairs).values()) == {2} and d.design.scenes == w.design.scenes  # 2 objects each
    assert set(Counter(o for _, o in pairs).values()) == {3} and d.design.objects == w.design.objects  # 3 scenes each
    together = Counter(tuple(sorted(o for s2, o in pairs if s2 == s)) for s in d.design.scenes)
    assert set(together) == {tuple(sorted(c)) for c in combinations(d.design.objects, 2)}  # each two objects meet once
    # the same episodes where both run them: the same configuration, so the same keys and numbers
    assert all(d.config_hash(m) == w.config_hash(m) for m in METHODS)
    assert {t.key for t in plan(d, tuple(METHODS))} < {t.key for t in plan(w, tuple(METHODS))}


def test_narrowing_a_paired_preset_keeps_only_its_pairs_and_names_them_when_none_is_left():
    p = preset("default", scenes="apartment,office")
    assert p.scene_objects() == (("apartment", "crate"), ("apartment", "robot"), ("office", "armchair"),
                                 ("office", "robot"))
    assert p.design.objects == ("crate", "armchair", "robot")  # the jug runs in neither: no empty column for it
    assert preset("default", objects="jug").design.scenes == ("loft", "corridor", "storage")
    with pytest.raises(ConfigError, match="studio/crate"):
        preset("default", scenes="studio", objects="jug")
    with pytest.raises(ConfigError, match="does not run jug in studio"):
        parse_reconstruction("studio,jug,bb", preset("default"))
    rows = [_row("to", "apartment", "crate", "bb", 80.0, 1.0, 0.7, preset="default"),
            _row("to", "apartment", "jug", "bb", 60.0, 2.0, 0.5, preset="default")]
    kept = selection(rows, preset("default", motions="bb"))
    assert [(r.key.scene, r.key.object) for r in kept] == [("apartment", "crate")]  # a stored pair outside the design


def test_narrowing_a_paired_preset_past_its_showcase_drops_the_showcase():
    p = preset("default", scenes="studio", objects="crate", motions="cbb")  # the showcase is studio / crate / SG
    assert p.scene_objects() == (("studio", "crate"),) and p.design.motions == ("cbb",)
    assert p.design.showcase == ()
    assert preset("default", scenes="studio", objects="crate").design.showcase == ("studio", "crate", "sg")


def test_an_episode_that_raises_is_reported_by_key_and_the_others_are_stored(tmp_path, monkeypatch):
    import bench.runner as runner

    p = preset("smoke", "studio", "jug", "bb,sg")

    def fake(p_, task, pictures=None):
        if task.key.motion == "sg" and task.key.method == "to":
            raise ValueError("mesh exploded")
        return task.key, {"coverage": 1.0, "completeness_cm": 1.0, "auc": 0.1}, [1.0] * p_.episode.steps

    monkeypatch.setattr(runner, "run_task", fake)
    with ResultsStore(tmp_path / "r.sqlite") as s:
        with pytest.raises(runner.EpisodeFailed, match="to studio jug sg run 0: ValueError: mesh exploded") as e:
            run(p, ("rw", "to"), s, workers=1, progress=False)
        assert e.value.ran == 3 and len(s.keys()) == 3


def test_the_horizon_is_part_of_the_mapping_methods_configuration_only(tmp_path, capsys):
    base, short = preset("smoke"), build({"planner": {"horizon": 15}}, preset("smoke"))
    assert base.config_hash("paparazzo") != short.config_hash("paparazzo")
    assert base.config_hash("ris") != short.config_hash("ris")
    assert base.config_hash("to") == short.config_hash("to") and base.config_hash("rw") == short.config_hash("rw")
    assert "N_h = 15" in short.describe()
    assert main(["--all", "--preset", "smoke", "--set", "planner.horizon=0", "--out", str(tmp_path)]) == 2
    assert "horizon" in capsys.readouterr().err


def test_only_narrows_the_run_to_the_named_episodes(tmp_path):
    out = tmp_path / "only"
    args = ["--all", "--preset", "smoke", "--only", "method=rw,scene=studio,object=jug,motion=bb,motion=sg",
            "--workers", "1", "--quiet", "--out", str(out)]
    assert main(args) == 0
    with ResultsStore(out / "results.sqlite") as s:
        keys = sorted((r.key.method, r.key.scene, r.key.object, r.key.motion) for r in s.rows())
    assert keys == [("rw", "studio", "jug", "bb"), ("rw", "studio", "jug", "sg")]


@pytest.mark.parametrize("only,message", [
    ("colour=red", "KEY=NAME with KEY one of method, scene, object, motion"),
    ("scene", "KEY=NAME"),
    ("scene=kitchen", "'kitchen'"),
])
def test_a_bad_only_filter_is_an_error_that_says_what_is_valid(tmp_path, capsys, only, message):
    assert main(["--all", "--preset", "smoke", "--only", only, "--out", str(tmp_path), "--quiet"]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "results.sqlite").exists() or _count(tmp_path / "results.sqlite") == 0


def test_only_and_the_matching_flag_together_are_refused(tmp_path, capsys):
    args = ["--all", "--preset", "smoke", "--only", "scene=studio", "--scenes", "loft", "--out", str(tmp_path)]
    assert main(args) == 2 and "--only and --scenes" in capsys.readouterr().err


def test_fresh_starts_an_empty_store_and_keeps_the_old_one_beside_it(tmp_path, capsys):
    db = tmp_path / "results.sqlite"
    key = EpisodeKey(method="rw", scene="studio", object="jug", motion="bb", run=0, config_hash="another-config")
    with ResultsStore(db) as s:
        s.put(key, {"coverage": 1.0, "completeness_cm": 1.0, "auc": 0.1}, [1.0] * 20, "v0", "smoke")
    before = db.read_bytes()
    tiny = ["--all", "--preset", "smoke", "--only", "method=rw,scene=studio,object=jug,motion=bb", "--out",
            str(tmp_path), "--quiet", "--workers", "1"]
    assert main([*tiny, "--fresh"]) == 0
    moved = [f for f in tmp_path.iterdir() if f.name.startswith("results.") and f.name != "results.sqlite"
             and f.suffix == ".sqlite"]
    assert len(moved) == 1 and moved[0].read_bytes() == before
    assert str(moved[0]) in capsys.readouterr().err
    assert _count(db) == 1  # the one episode run now, not the other configuration's
    with ResultsStore(moved[0]) as s:
        assert [r.key for r in s.rows()] == [key]
    # with --no-run there would be nothing to put in its place: refused, nothing moved or overwritten
    report = (tmp_path / "report.md").read_bytes()
    assert main([*tiny, "--fresh", "--no-run"]) == 2
    assert "--fresh" in capsys.readouterr().err and (tmp_path / "report.md").read_bytes() == report
    assert _count(db) == 1
    with pytest.raises(SystemExit):
        main(["--all", "--fresh", "--resume", "--out", str(tmp_path)])


def test_the_reconstruction_figure_draws_each_method_for_one_episode(tmp_path, capsys):
    args = [
        "--all",
        "--preset",
        "smoke",
        "--only",
        "method=rw,scene=studio,object=jug,motion=bb",
        "--workers",
        "1",
        "--quiet",
        "--out",
        str(tmp_path),
        "--reconstruction",
        "studio,jug,bb",
    ]
    assert main(args) == 0
    png = tmp_path / "reconstruction_studio_jug_bb_0.png"
    assert png.stat().st_size > 10_000 and str(png) in capsys.readouterr().err


def test_all_draws_the_presets_showcase_once_and_not_where_the_run_leaves_it_out(tmp_path, monkeypatch, capsys):
    smoke = PRESETS["smoke"]
    monkeypatch.setitem(PRESETS, "smoke", {**smoke, "design": {**smoke["design"], "showcase": ("studio", "jug", "bb")}})
    args = ["--all", "--preset", "smoke", "--only", "method=rw,scene=studio,object=jug,motion=bb", "--workers", "1",
            "--quiet", "--out", str(tmp_path)]
    png = tmp_path / "reconstruction_studio_jug_bb_0.png"
    assert main(args) == 0 and png.stat().st_size > 10_000
    assert (
        "![reconstruction_studio_jug_bb_0](reconstruction_studio_jug_bb_0.png)" in (tmp_path / "report.md").read_text()
    )
    capsys.readouterr()
    assert main(args) == 0 and "reconstruction: running" not in capsys.readouterr().err  # nothing ran: kept
    png.unlink()
    assert main(args + ["--no-run"]) == 0 and not png.exists()  # --no-run runs no episode, this one neither
    other = tmp_path / "loft"
    assert main(["--all", "--preset", "smoke", "--only", "method=rw,scene=loft,object=jug,motion=bb", "--workers",
                 "1", "--quiet", "--out", str(other)]) == 0
    assert not list(other.glob("reconstruction_*.png"))  # the showcase is not among this run's episodes


@pytest.mark.parametrize("spec,message", [("studio,jug", "SCENE,OBJECT,MOTION"), ("studio,teapot,bb", "'teapot'"),
                                          ("studio,jug,bb,3", "[0, 0]")])
def test_a_bad_reconstruction_episode_is_refused_before_anything_runs(tmp_path, capsys, spec, message):
    assert main(["--all", "--preset", "smoke", "--out", str(tmp_path), "--reconstruction", spec, "--quiet"]) == 2
    assert message in capsys.readouterr().err
    assert not (tmp_path / "results.sqlite").exists() or _count(tmp_path / "results.sqlite") == 0


def test_the_report_sets_our_orderings_beside_the_papers_and_links_every_figure(tmp_path):
    from bench.report import PAPER, ordering

    p = preset("smoke", motions="bb")
    # ours: under BB, TO above Paparazzo by coverage (the paper has Paparazzo first), the same order by AUC
    rows = [_row("paparazzo", "studio", "jug", "bb", 70.0, 1.0, 0.8), _row("to", "studio", "jug", "bb", 75.0, 1.0, 0.7),
            _row("ris", "studio", "jug", "bb", 60.0, 2.0, 0.6), _row("rw", "studio", "jug", "bb", 40.0, 3.0, 0.4)]
    (tmp_path / "coverage_vs_step.png").write_bytes(b"png")
    text = _report(rows, p, tmp_path, with_rows=False)
    assert "| BB | coverage | TO > Paparazzo > RIS > RW | Paparazzo > TO > RIS > RW | **differs** |" in text
    assert "| BB | AUC | Paparazzo > TO > RIS > RW | Paparazzo > TO > RIS > RW | same |" in text
    assert "| BB | Paparazzo | 70.00 / 1.00 / 0.800 | 1 | 81.51 / 0.77 / 0.75 |" in text
    assert "not the paper's Gibson / Matterport3D scans" in text and "![coverage_vs_step](coverage_vs_step.png)" in text
    assert "**Table 1." in text and "**Table S." not in text  # no SG in this preset: no Table S
    assert set(PAPER) == {"bb", "cbb", "fb", "sg"} and all(set(v) == set(METHODS) for v in PAPER.values())
    assert ordering({"rw": 1.0, "to": 1.0}) == "RW > TO"  # a tie keeps the paper's table order
    assert "Where ours differs" not in text  # without the rows, no paired differences
    assert "Beyond the paper" not in text  # bench.estimators has not written its tables here


def test_the_report_carries_the_estimator_tables_once_bench_estimators_has_written_them(tmp_path):

    p = preset("smoke", motions="bb")
    rows = [_row(m, "studio", "jug", "bb", 50.0, 1.0, 0.5) for m in METHODS]
    (tmp_path / "table_estimators.md").write_text("**Table E. a title.**\n\n| estimator |\n|---|\n| ekf |\n")
    text = _report(rows, p, tmp_path)
    assert "## Beyond the paper" in text and "**Table E. a title.**" in text and "Table N." not in text


def test_where_the_ordering_differs_the_report_gives_the_paired_difference_of_the_swapped_pair(tmp_path):
    from bench.report import paired

    p = preset("smoke", motions="bb")
    rows = []
    for scene, r, d in (("studio", 0, 4.0), ("loft", 0, 2.0), ("studio", 1, -1.0)):  # RIS - TO: +4, +2, -1 points
        rows += [_row(m, scene, "jug", "bb", cov, 1.0, auc, r) for m, cov, auc in
                 (("to", 70.0, 0.7), ("ris", 70.0 + d, 0.6), ("paparazzo", 80.0, 0.8), ("rw", 40.0, 0.4))]
    mean, se, n, won = paired(rows, "ris", "to", "bb", "coverage")
    assert (
        (n, won) == (3, 2)
        and mean == pytest.approx(5.0 / 3)
        and se == pytest.approx(np.std([4, 2, -1], ddof=1) / 3**0.5)
    )
    text = _report(rows, p, tmp_path)
    assert "### Where ours differs" in text
    why = [ln for ln in text.splitlines() if ln.startswith("- BB, coverage")]
    assert len(why) == 1 and "RIS above TO" in why[0] and "+1.67 +- 1.45 points, 2 of 3 won" in why[0]
    assert "within two standard errors" in why[0] and "A measurement of why" not in text  # a tie: no cause cited
    assert not [ln for ln in text.splitlines() if ln.startswith("- BB, AUC")]  # the same order by AUC


def test_each_estimator_and_gate_pair_is_a_configuration_of_its_own_in_the_same_store(tmp_path, capsys):
    from bench import estimators

    base = preset("smoke")
    other = estimators.pair_config(base, "fixed_lag", "calibrated")
    assert estimators.pair_config(base, "ekf", "paper") == base  # the preset's own pair
    assert other.config_hash("to") != base.config_hash("to")
    assert "estimator fixed_lag, calibrated gate" in other.describe()
    with pytest.raises(ConfigError, match="kalman.*ekf.*fixed_lag"):
        estimators.pair_config(base, "kalman", "paper")
    args = ["--preset", "smoke", "--methods", "to", "--only", "scene=studio,object=jug,motion=bb", "--workers", "1",
            "--quiet", "--out", str(tmp_path)]
    assert estimators.main(args) == 0
    printed = capsys.readouterr().out
    with ResultsStore(tmp_path / "results.sqlite") as store:
        hashes = {r.config_hash for r in store.rows()}
    assert hashes == {estimators.pair_config(base, e, g).config_hash("to") for e, g in estimators.PAIRS}
    assert all((tmp_path / f"config-{h}.toml").exists() for h in hashes)
    for stem in ("table_estimators", "table_noise"):
        lines = [
            ln
            for ln in (tmp_path / f"{stem}.md").read_text().splitlines()
            if ln.startswith("| ekf") or ln.startswith("| fixed_lag")
        ]
        assert len(lines) == 4 and all("| 1 |" in ln for ln in lines) and (tmp_path / f"{stem}.csv").exists()
    assert "Table E." in printed and "Table N." in printed
    assert estimators.main(args[:-2] + ["--no-run", "--out", str(tmp_path)]) == 0  # from the store alone
    assert estimators.main(["--methods", "kalman", "--out", str(tmp_path)]) == 2


def _report(rows, p, out, with_rows=True) -> str:
    from bench.report import write_report

    tables = build_tables(rows, p)
    return write_report([to_markdown(t) for t in tables], tables, p, out, rows if with_rows else None).read_text()


def test_the_report_prints_only_what_its_store_measured(tmp_path):
    """Two synthetic stores that differ in one episode's coverage give reports that differ exactly
    where that number enters; neither carries a number measured elsewhere."""
    p = preset("smoke", motions="bb")
    a = [_row(m, "studio", "jug", "bb", cov, 1.0, cov / 100) for m, cov in
         (("rw", 40.0), ("ris", 60.0), ("to", 75.0), ("paparazzo", 80.0))]
    b = [r if r.key.method != "to" else dataclasses.replace(r, metrics={**r.metrics, "coverage": 85.0}) for r in a]
    (tmp_path / "a").mkdir(), (tmp_path / "b").mkdir()
    ta, tb = _report(a, p, tmp_path / "a"), _report(b, p, tmp_path / "b")
    assert ta != tb
    assert "| BB | TO | 75.00 / 1.00 / 0.750 | 1 |" in ta and "| BB | TO | 85.00 / 1.00 / 0.750 | 1 |" in tb
    assert (
        "| BB | coverage | Paparazzo > TO > RIS > RW |" in ta and "| BB | coverage | TO > Paparazzo > RIS > RW |" in tb
    )
    for frozen in ("65.3", "76.4", "52.0", "66.4", "74.9", "87.4"):  # numbers of a dated docs page, not of this store
        assert frozen not in ta and frozen not in tb


def test_the_report_gives_each_methods_refused_share_per_motion_from_its_rows(tmp_path):
    """Refused / (registered + refused), in all and by reason, from the rows' counts, and the
    wrong-axis episodes (measurements over 10 deg RMS); rows stored before the counts existed are
    left out, not read as zero."""
    from pz.registration import REFUSALS

    p = preset("smoke", motions="bb")
    counts = {"to": (30, {"overlap": 6, "turn": 4}), "paparazzo": (45, {"fit": 5})}
    rows = []
    for m in METHODS:
        r = _row(m, "studio", "jug", "bb", 50.0, 1.0, 0.5)
        if m in counts:
            measured, refused = counts[m]
            r = dataclasses.replace(r, metrics={**r.metrics, "measured": measured, "unregistered_lost": 2,
                                                "new_points": 1000, **{f"refused_{k}": refused.get(k, 0)
                                                                       for k in REFUSALS},
                                                "meas_rmse_deg": 57.0 if m == "to" else 0.3})
        rows.append(r)
    text = _report(rows, p, tmp_path)
    assert "## Registration: frames refused per method and motion" in text
    to = next(ln for ln in text.splitlines() if ln.startswith("| BB | TO | 25.0 |"))  # 10 of 40 tried
    assert to.split(" | ")[3:8] == ["15.0", "0.0", "0.0", "10.0", "0.0"]  # overlap, fit, degenerate, gate, other
    assert to.endswith("| 1 of 1 |")  # its measurements 57 deg off: a wrong-axis episode
    assert next(ln for ln in text.splitlines() if ln.startswith("| BB | Paparazzo | 10.0 |")).endswith("| 0 of 1 |")
    assert any(ln.startswith("| BB | Paparazzo | 10.0 | 0.0 | 10.0 |") for ln in text.splitlines())
    section = text.split("## Registration")[1].split("## Tables")[0]
    assert "| BB | RIS |" not in section and "| BB | RW |" not in section  # their rows have no counts
    assert "| Paparazzo - TO, coverage points | +0.00 (0/1) |" in text  # one episode: no standard error


def test_a_camera_too_small_to_detect_the_object_is_tabled_as_not_detected_not_as_a_measurement(tmp_path):
    """At 16 x 16 px no frame holds the detection's pixels: every cell says "not detected" instead
    of printing 0.00 / inf / 0.00, the CSV counts the episodes, the caption says why."""
    from bench import tables

    out = tmp_path / "out"
    args = ["--preset", "smoke", "--only", "method=to,scene=studio,object=jug,motion=bb", "--workers", "1",
            "--quiet", "--set", "sim.camera.width=16", "--set", "sim.camera.height=16", "--out", str(out)]
    assert tables.main(args) == 0
    md = (out / "table1.md").read_text()
    line = next(ln for ln in md.splitlines() if ln.startswith("| BB | TO |"))
    assert "not detected" in line and "inf" not in line and "0.00" not in line
    assert "1 episodes never detected the object" in md
    csv_row = next(r for r in (out / "table1.csv").read_text().splitlines() if r.startswith("bb,to,TO,Average"))
    assert csv_row.endswith(",1,1,0")  # episodes, not detected, not registered
