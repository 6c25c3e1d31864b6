"""The results store: episodes round-trip, a stored key is never written twice, a killed
writer leaves whole rows only, and a file that is not a results database is refused untouched."""

import multiprocessing
import os
import signal
import sqlite3
import time

import pytest

from bench.store import EpisodeKey, ResultsStore, StoreError


def _key(run=0, method="to", config="cfg1"):
    return EpisodeKey(method=method, scene="apartment", object="crate", motion="bb", run=run, config_hash=config)


def test_an_episode_round_trips(tmp_path):
    with ResultsStore(tmp_path / "results.db") as s:
        assert s.put(_key(), {"coverage": 41.5, "auc": 0.3}, [0.0, 10.0, 41.5], "0.1.0", "smoke")
    with ResultsStore(tmp_path / "results.db") as s:  # reopened: it was on disk
        (row,) = s.rows()
    assert row.key == _key() and row.metrics == {"coverage": 41.5, "auc": 0.3} and row.preset == "smoke"
    assert row.curve == [0.0, 10.0, 41.5] and row.config_hash == "cfg1" and row.code_version == "0.1.0"


def test_a_stored_key_is_not_written_twice_and_other_configurations_sit_beside_it(tmp_path):
    with ResultsStore(tmp_path / "r.db") as s:
        assert s.put(_key(), {"coverage": 1.0}, [1.0], "v", "smoke")
        assert not s.put(_key(), {"coverage": 99.0}, [99.0], "v", "smoke")  # a re-run of the same episode
        assert s.put(_key(run=1), {"coverage": 2.0}, [2.0], "v", "smoke")
        assert s.put(_key(config="cfg2"), {"coverage": 3.0}, [3.0], "v", "smoke")  # another configuration
        assert s.has(_key()) and not s.has(_key(run=2))
        assert [r.metrics["coverage"] for r in s.rows(["cfg1"])] == [1.0, 2.0]
        assert [r.metrics["coverage"] for r in s.rows(["cfg2"])] == [3.0]
        assert s.keys() == {_key(), _key(run=1), _key(config="cfg2")}


def test_a_store_of_the_first_schema_is_upgraded_with_every_row_and_its_old_table_kept(tmp_path):
    path = tmp_path / "results.sqlite"
    with sqlite3.connect(path) as c:
        c.execute("CREATE TABLE meta (name TEXT PRIMARY KEY, value TEXT NOT NULL)")
        c.execute("INSERT INTO meta VALUES ('schema_version', '1')")
        c.execute("CREATE TABLE episodes (method TEXT NOT NULL, scene TEXT NOT NULL, object TEXT NOT NULL, "
                  "motion TEXT NOT NULL, run INTEGER NOT NULL, preset TEXT NOT NULL, metrics TEXT NOT NULL, "
                  "curve TEXT NOT NULL, config_hash TEXT NOT NULL, code_version TEXT NOT NULL, written REAL NOT NULL, "
                  "PRIMARY KEY (method, scene, object, motion, run, preset))")
        for run, preset, h in ((0, "default", "h1"), (1, "default", "h1"), (0, "default+fixed_lag+paper", "h2")):
            c.execute("INSERT INTO episodes VALUES ('to', 'studio', 'crate', 'bb', ?, ?, ?, '[1.0]', ?, 'v', 0)",
                      (run, preset, f'{{"coverage": {run + 10 * (h == "h2")}}}', h))
    with ResultsStore(path) as s:
        rows = s.rows()
    assert [(r.key.run, r.config_hash, r.preset, r.metrics["coverage"]) for r in rows] == [
        (0, "h1", "default", 0), (0, "h2", "default+fixed_lag+paper", 10), (1, "h1", "default", 1)]  # in key order
    with sqlite3.connect(path) as c:
        assert c.execute("SELECT COUNT(*) FROM episodes_v1").fetchone()[0] == 3
        assert c.execute("SELECT value FROM meta WHERE name = 'schema_version'").fetchone()[0] == "2"


def _writer(path, n):
    s = ResultsStore(path)
    for i in range(n):
        s.put(_key(run=i), {"coverage": float(i)}, [float(i)] * 500, "v", "smoke")


def test_a_writer_killed_midway_leaves_whole_rows_only(tmp_path):
    path = tmp_path / "r.db"
    ResultsStore(path).close()
    p = multiprocessing.get_context("spawn").Process(target=_writer, args=(str(path), 100000))
    p.start()
    deadline = time.monotonic() + 60.0
    with ResultsStore(path) as s:
        while not s.rows():  # wait for the writer to get going
            assert p.is_alive() and time.monotonic() < deadline, "the writer never wrote"
            time.sleep(0.01)
    os.kill(p.pid, signal.SIGKILL)
    p.join()
    with ResultsStore(path) as s:
        rows = s.rows()
        assert rows and all(r.curve == [float(r.key.run)] * 500 for r in rows)
        assert sorted(r.key.run for r in rows) == list(range(len(rows)))  # none lost in between, none twice
        assert s.put(_key(run=len(rows)), {"coverage": 0.0}, [], "v", "smoke")  # and it takes writes again


@pytest.mark.parametrize("content", [b"not a database at all\n" * 50, b"SQLite format 3\x00" + b"\x07" * 2000])
def test_a_file_that_is_not_a_results_database_is_refused_and_left_alone(tmp_path, content):
    path = tmp_path / "results.db"
    path.write_bytes(content)
    with pytest.raises(StoreError, match="not a usable results database"):
        ResultsStore(path)
    assert path.read_bytes() == content


def test_another_programs_database_is_refused(tmp_path):
    path = tmp_path / "other.db"
    with sqlite3.connect(path) as c:
        c.execute("CREATE TABLE users (name TEXT)")
    before = path.read_bytes()
    with pytest.raises(StoreError, match="not a results store"):
        ResultsStore(path)
    assert path.read_bytes() == before


# -- stores read as they are, or refused (bench.tables --no-run)

def _one_run(tmp_path):
    from bench import tables

    out = tmp_path / "out"
    one = ["--preset", "smoke", "--only", "method=to,scene=studio,object=jug,motion=bb", "--workers", "1", "--quiet",
           "--out", str(out)]
    assert tables.main(one) == 0
    return tables, one, out


def test_no_run_on_a_deleted_or_unusable_store_is_an_error_and_the_tables_stay_as_they_were(tmp_path, capsys):
    tables, one, out = _one_run(tmp_path)
    before = (out / "table1.md").read_text()
    (out / "results.sqlite").unlink()
    assert tables.main([*one, "--no-run"]) == 2
    assert "does not exist" in capsys.readouterr().err and (out / "table1.md").read_text() == before
    (out / "results.sqlite").symlink_to("/dev/null")
    assert tables.main([*one, "--no-run"]) == 2
    assert "not a regular file" in capsys.readouterr().err and (out / "table1.md").read_text() == before
    (out / "results.sqlite").unlink()
    assert tables.main([*one, "--no-run", "--allow-empty"]) == 0  # asked for: empty tables
    nowhere = tmp_path / "never-run"
    assert tables.main([*one[:-1], str(nowhere), "--no-run", "--allow-empty"]) == 2
    assert not nowhere.exists()  # --no-run never creates a folder


def test_a_config_file_that_is_not_its_hashs_configuration_is_refused_by_a_run_and_not_linked(tmp_path, capsys):
    tables, one, out = _one_run(tmp_path)
    (f,) = out.glob("config-*.toml")
    f.write_text(f.read_text().replace("steps = 20", "steps = 21"))
    assert tables.main(one) == 2
    assert f.name in capsys.readouterr().err
    assert tables.main([*one, "--no-run"]) == 0
    assert "does not match its hash" in capsys.readouterr().err and f.name not in (out / "report.md").read_text()


@pytest.mark.parametrize("metrics, curve, named", [
    ("{}", "[1.0]", "metrics['coverage'] is None"),
    ('{"coverage": "lots"}', "[1.0]", "metrics['coverage'] is 'lots'"),
    ('{"coverage": 1.0, "auc": null}', "[1.0]", "metrics['auc'] is None"),
    ('{"coverage": 1.0}', "[]", "curve is empty"),
])
def test_a_malformed_row_is_a_store_error_that_names_the_row(tmp_path, metrics, curve, named):
    path = tmp_path / "r.sqlite"
    with ResultsStore(path) as s:
        s.put(_key(), {"coverage": 1.0}, [1.0], "0.1.0", "smoke")
    with sqlite3.connect(path) as c:
        c.execute("UPDATE episodes SET metrics = ?, curve = ?", (metrics, curve))
    with ResultsStore(path, readonly=True) as s, pytest.raises(StoreError) as err:
        s.rows()
    assert named in str(err.value) and "to apartment crate bb run 0" in str(err.value)


def test_two_only_options_narrow_to_both():
    import argparse

    from bench import cli

    ap = argparse.ArgumentParser()
    cli.add_config_options(ap)
    cli.add_design_options(ap)
    args = ap.parse_args(["--preset", "smoke", "--only", "method=to,scene=studio", "--only", "motion=bb"])
    cfg, methods = cli.configured(args)
    assert methods == ("to",) and cfg.design.scenes == ("studio",) and cfg.design.motions == ("bb",)


def test_two_config_files_apply_in_turn(tmp_path):
    from bench.presets import resolve

    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text("[planner]\nhorizon = 15\n[episode]\nsteps = 30\n")
    b.write_text("[planner]\nhorizon = 20\n")
    cfg = resolve("smoke", [a, b])
    assert cfg.planner.horizon == 20 and cfg.episode.steps == 30
