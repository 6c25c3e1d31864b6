"""The command-line entry points run and write what they promise."""

import json

import numpy as np

from bench import perf
from pz.sim.__main__ import main as sim_main


def test_sim_list_prints_scenes_objects_and_motions(capsys):
    assert sim_main(["--list"]) == 0
    out = capsys.readouterr().out
    for word in ("storage", "loft", "armchair", "jug", "Stop & Go"):
        assert word in out


def test_sim_demo_writes_topdown_map_and_frames(tmp_path):
    out = tmp_path / "demo"
    assert sim_main(["demo", "--steps", "6", "--width", "48", "--out", str(out), "--agent", "scripted"]) == 0
    for name in ("topdown.png", "frames.png", "summary.json", "frames/step0000_rgb.png", "frames/step0006_mask.png"):
        assert (out / name).is_file(), name
    assert json.loads((out / "summary.json").read_text())["steps"] == 6


def test_perf_sim_prints_json_figures_last(capsys):
    assert perf.main(["sim", "--steps", "8"]) == 0
    last = capsys.readouterr().out.strip().splitlines()[-1]
    figures = json.loads(last)
    assert figures["sim_step_ms_512"] > 0 and figures["sim_step_ms_256"] > 0


def test_perf_registration_writes_its_json_and_error_picture_for_the_configured_registration(tmp_path):
    """One set-up, the configured one (an older registration is an older commit's: ``--before``)."""
    out = tmp_path / "reg.json"
    assert perf.main(["registration", "--steps", "3", "--objects", "jug", "--motions", "fb", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    seqs = res["sequences"]
    assert [(s["object"], s["motion"]) for s in seqs] == [("jug", "fb")]
    assert seqs[0]["setup"] in res["summary"] and res["summary"]["lost"]["gap"] > 0
    assert all(s["measured"] == 2 and s["drift_step"] == 2 for s in seqs)
    assert (tmp_path / "reg.png").stat().st_size > 0


def test_the_paparazzo_command_runs_each_entry_as_python_m_does(tmp_path, capsys):
    """``paparazzo tables`` / ``episode`` are the modules' own mains; an unknown command exits 2
    listing the valid ones; the installed script (``project.scripts``) runs them from a shell."""
    import subprocess
    import sys
    from pathlib import Path

    from bench import console

    assert console.main(["tables", "--preset", "smoke", "--print-config"]) == 0
    assert "[design]" in capsys.readouterr().out
    assert console.main(["nowhere"]) == 2
    assert "valid: tables, episode, perf, sim" in capsys.readouterr().err
    exe = Path(sys.executable).parent / "paparazzo"
    assert exe.exists(), "the package is not installed with its script (make setup installs it)"
    r = subprocess.run([str(exe), "episode", "studio", "jug", "bb", "to", "--preset", "smoke", "--quiet"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0 and "TO on studio / jug / bb" in r.stdout, r.stderr[-500:]


def test_the_step_and_planner_timings_run_the_episode_of_the_seed_they_are_given(monkeypatch):
    """``bench.perf step`` / ``planner`` time the episode of their ``seed`` (they ignored it)."""
    import types

    import pz.episode
    import pz.sim

    seen = []

    def fake_run(world, policy, seed, *a, **k):
        seen.append(seed)
        t = {p: np.ones(3) for p in ("mapper", "estimator", "policy", "sim", "scoring")}
        return types.SimpleNamespace(times_ms=t, registered=np.ones(3, bool), modes=["tracking"] * 3)

    monkeypatch.setattr(pz.episode, "run_episode", fake_run)
    monkeypatch.setattr(pz.sim, "World", lambda *a, **k: None)
    monkeypatch.setattr(perf, "_EPISODES", {})
    perf.bench_step(steps=3, seed=7)
    assert seen == [7, 7, 7, 7]
