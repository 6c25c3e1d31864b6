"""bench.gap: a configuration and its oracle twin in one store, their paired difference in gap.md
computed from the stored rows."""

from bench.config import METHODS
from bench.gap import main, oracle_twin
from bench.presets import resolve
from bench.store import ResultsStore
from bench.tables import selection


def test_the_gap_table_is_the_paired_difference_of_the_stored_rows(tmp_path):
    out = tmp_path / "gap"
    assert main(["--preset", "smoke", "--only", "method=to,scene=studio,object=jug,motion=sg", "--out", str(out),
                 "--quiet", "--workers", "1"]) == 0
    p = resolve("smoke")
    with ResultsStore(out / "results.sqlite", readonly=True) as store:
        rows = store.rows()
    real, oracle = selection(rows, p, ("to",)), selection(rows, oracle_twin(p), ("to",))
    assert len(real) == len(oracle) == 1 and real[0].config_hash != oracle[0].config_hash
    d = real[0].metrics["coverage"] - oracle[0].metrics["coverage"]
    line = next(ln for ln in (out / "gap.md").read_text().splitlines() if ln.startswith(f"| SG | {METHODS['to']} |"))
    assert f"{d:+.2f}" in line


def test_the_gap_refuses_an_oracle_configuration(capsys):
    assert main(["--preset", "smoke", "--set", "mapper.registration.kind=oracle", "--no-run"]) == 2
    assert "oracle" in capsys.readouterr().err


def test_the_reacquisition_probe_finds_oracle_frames_right_and_overlapping():
    """With every frame 'lost' (guess_max_age 0) and the oracle registering each at its true pose,
    the probe records every detected frame after the first as registered, none wrong, and most
    of them overlapping P (measured before the merge) by 60 % or more."""
    from bench.reacquire import LostFrameProbe, figures, summarise
    from bench.runner import Task, episode
    from bench.store import EpisodeKey

    p = resolve("smoke", sets=["mapper.registration.kind=oracle", "mapper.guess_max_age=0"])
    key = EpisodeKey(method="to", scene="studio", object="jug", motion="bb", run=0, config_hash=p.config_hash("to"))
    probe = LostFrameProbe(p.mapper.guess_max_age)
    r, _, _ = episode(p, Task(key=key, seed=p.seed), observers=(probe,))
    recs = probe.records
    assert len(recs) == r.summary()["detected"] - 1 and all(x["registered"] and not x["wrong"] for x in recs)
    assert max(x["error_mm"] for x in recs) < 1e-3
    bins = {b["bin"]: b for b in summarise(recs)}
    assert bins[">= 60 %"]["frames"] >= 0.5 * len(recs) and bins[">= 60 %"]["registered_pct"] == 100.0
    f = figures(recs, summarise(recs))  # the JSON line: shares of all lost frames, none wrong
    assert f["registered_share_overlap_ge60"] == 100.0 and f["wrong"] == 0 and f["wrong_share"] == 0.0
    assert f["lost_frames"] == f["registered"] == len(recs) and f["tried_share"] == 100.0


def test_the_gap_table_counts_a_wrong_axis_episode_of_the_real_rows_only():
    """Table G's last column counts the real rows whose measurements are more than 10 deg off (RMS)."""
    from types import SimpleNamespace

    from bench.gap import gap_rows

    def row(run, coverage, rms):
        key = SimpleNamespace(method="to", motion="sg", scene="studio", object="jug", run=run)
        return SimpleNamespace(key=key, metrics={"coverage": coverage, "meas_rmse_deg": rms})

    real = [row(0, 50.0, 12.0), row(1, 60.0, 3.0), row(2, 40.0, 10.0)]
    oracle = [row(0, 55.0, 30.0), row(1, 61.0, 30.0), row(2, 45.0, 30.0)]
    (line,) = gap_rows(real, oracle, ["sg"], ["to"])
    assert line[-1] == "1" and line[5] == "3"  # 10.0 is not over the bound; the oracle's rows are not counted
