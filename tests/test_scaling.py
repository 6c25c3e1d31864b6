"""bench.scaling: the runners' throughput and the workers' memory, measured on a tiny set."""

from bench import scaling


def test_scaling_times_each_runner_into_its_own_store_and_measures_the_workers_memory(tmp_path, capsys):
    args = ["--preset", "smoke", "--only", "scene=studio,object=jug,motion=bb,method=rw,method=to",
            "--runners", "pool1", "--paper-steps", "0", "--out", str(tmp_path)]
    assert scaling.main(args) == 0
    text = (tmp_path / "scaling.md").read_text()
    row = next(ln for ln in text.splitlines() if ln.startswith("| local, 1 worker"))
    _, label, episodes, wall, per_hour, peak, _ = [c.strip() for c in row.split("|")]
    # The table rounds the wall time to 0.1 s and the rate to 1 per hour: the rate must lie within
    # what the rounded wall time allows.
    w, ph = float(wall), float(per_hour)
    assert episodes == "2" and w > 0
    assert 2 * 3600 / (w + 0.05) - 0.5 <= ph <= 2 * 3600 / max(w - 0.05, 1e-9) + 0.5
    assert 0.1 < float(peak.split()[0]) < 8.0  # GiB: a worker holds the world, the mapper and Open3D
    assert (tmp_path / "scaling.png").stat().st_size > 0 and (tmp_path / "pool1" / "results.sqlite").exists()
    assert scaling.main(args[:-2] + ["--runners", "pool9", "--out", str(tmp_path)]) == 2
    assert "valid: pool1, pool2, ray1, ray2" in capsys.readouterr().err


def test_the_projection_scales_the_mean_step_to_500_steps_and_the_whole_protocol():
    from bench.store import EpisodeKey, EpisodeRow

    rows = [
        EpisodeRow(
            key=EpisodeKey(method=m, scene="apartment", object="robot", motion="bb", run=0, config_hash="h"),
            preset="paper",
            metrics={"ms_per_step": {"sim": 100.0, "mapper": ms - 100.0}},
            curve=[],
            code_version="v",
            written=0.0,
        )
        for m, ms in (("rw", 200.0), ("to", 300.0), ("ris", 300.0), ("paparazzo", 600.0))
    ]
    pr = scaling.projection(rows, 40)
    assert pr["episode_s"] == {"rw": 100.0, "to": 150.0, "ris": 150.0, "paparazzo": 300.0}
    assert abs(pr["core_hours"] - 480 * 700.0 / 3600.0) < 1e-9
