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
