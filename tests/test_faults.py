"""Runs that survive their users: the fault campaign case by case, signals, locks, Ray, resumes."""

import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time

import pytest

from bench import faults
from bench.runner import RAY_CONNECT_TIMEOUT_S, worker_cap
from bench.tables import main
from tests.conftest import stored_episodes as _count

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
# episodes long enough that a signal lands mid-run: rw only, one pair, several runs
LONG = ["--all", "--preset", "smoke", "--only", "method=rw,scene=studio,object=jug", "--set", "episode.steps=60",
        "--quiet"]
CASES = faults.cases()


@pytest.mark.parametrize("case", CASES, ids=[f"{c.area}: {c.given}" for c in CASES])
def test_each_fault_of_the_campaign_ends_as_promised(case, tmp_path):
    why = case.check(tmp_path)
    if why is not None and why.startswith("skip:"):
        pytest.skip(why)
    assert why is None, f"{case.given}: expected {case.expected}; got {why}"


def test_the_campaign_covers_at_least_forty_faults_across_the_tools_and_the_api():
    areas = {c.area for c in CASES}
    assert len(CASES) >= 40
    assert {"bench.tables", "pz.sim demo"} <= areas and len(areas) >= 10


def _start(out, *extra, **kw):
    return subprocess.Popen([sys.executable, "-m", "bench.tables", *LONG, "--out", str(out), *extra], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def _children(pid: int) -> list[int]:
    out = subprocess.run(["ps", "-eo", "pid=,ppid="], capture_output=True, text=True).stdout
    return [int(a) for a, b in (line.split() for line in out.splitlines()) if int(b) == pid]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = subprocess.run(["ps", "-o", "stat=", "-p", str(pid)], capture_output=True, text=True).stdout.strip()
    return bool(stat) and not stat.startswith("Z")


def _wait_for_rows(p, db, n, timeout=300):
    deadline = time.monotonic() + timeout
    while _count(db) < n and p.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    assert p.poll() is None, f"the run ended before {n} rows were stored: {p.stderr.read()[-1500:]}"


def _gone(pids, timeout=10.0) -> list[int]:
    deadline = time.monotonic() + timeout
    while any(_alive(q) for q in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    return [q for q in pids if _alive(q)]


def test_sigterm_to_the_parent_alone_keeps_the_finished_episodes_ends_the_workers_and_exits_143(tmp_path):
    p = _start(tmp_path, "--runs", "8", "--workers", "2")
    _wait_for_rows(p, tmp_path / "results.sqlite", 1)
    workers = _children(p.pid)
    assert workers, "the run should have worker processes"
    t0 = time.monotonic()
    p.send_signal(signal.SIGTERM)  # the parent only, as a scheduler or `kill PID` sends it
    _, err = p.communicate(timeout=60)
    assert p.returncode == 143 and time.monotonic() - t0 < 30
    assert "terminated (SIGTERM): the finished episodes are stored" in err and "Traceback" not in err
    assert _gone(workers) == []
    assert _count(tmp_path / "results.sqlite") >= 1


def test_a_parent_killed_alone_takes_its_workers_with_it(tmp_path):
    p = _start(tmp_path, "--runs", "8", "--workers", "2")
    _wait_for_rows(p, tmp_path / "results.sqlite", 1)
    workers = _children(p.pid)
    assert workers
    p.kill()  # SIGKILL to the parent alone, as the OOM killer does
    p.wait(timeout=30)
    assert _gone(workers) == [], "the workers outlived their parent"


def test_a_second_run_into_the_same_folder_is_refused_while_the_first_runs(tmp_path):
    first = _start(tmp_path, "--runs", "4", "--workers", "1")
    _wait_for_rows(first, tmp_path / "results.sqlite", 1)
    second = _start(tmp_path, "--runs", "4", "--workers", "1")
    _, err = second.communicate(timeout=120)
    assert second.returncode == 2 and "another run is writing into" in err and "Traceback" not in err
    assert first.poll() is None
    _, err = first.communicate(timeout=600)
    assert first.returncode == 0, err[-1500:]
    assert _count(tmp_path / "results.sqlite") == 2 * 4  # smoke runs bb and sg: four runs of each


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]  # free once the socket closes: nothing listens there


def test_a_ray_address_where_no_cluster_answers_is_refused_within_the_timeout_and_writes_nothing(tmp_path, capsys):
    t0 = time.monotonic()
    assert main([*LONG, "--ray", f"127.0.0.1:{_closed_port()}", "--out", str(tmp_path / "o")]) == 2
    assert time.monotonic() - t0 < RAY_CONNECT_TIMEOUT_S + 20
    assert "no Ray cluster answers" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_workers_beyond_the_machines_cores_are_capped_with_a_warning():
    cores = len(os.sched_getaffinity(0))
    n, warning = worker_cap(1000)
    assert 1 <= n <= cores and "--workers 1000" in warning and f"using {n}" in warning
    assert worker_cap(1) == (1, None)


def test_memory_caps_the_workers_too(monkeypatch):
    from bench import runner

    monkeypatch.setattr(runner, "_available_bytes", lambda: int(1.6 * runner.WORKER_BYTES))
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: set(range(64)), raising=False)
    n, warning = worker_cap(8)
    assert n == 1 and "available" in warning


def _tables_files(out) -> dict:
    return {f: (out / f).read_bytes() for f in sorted(os.listdir(out)) if f.split(".")[-1] in ("md", "csv", "tex")}


@pytest.mark.parametrize("group", [False, True], ids=["parent only", "whole group"])
def test_a_run_killed_at_three_points_and_resumed_stores_every_episode_once_with_identical_tables(tmp_path, group):
    runs = ["--runs", "6", "--workers", "2", "--set", "episode.steps=30"]
    whole = _start(tmp_path / "whole", *runs)
    _, err = whole.communicate(timeout=600)
    assert whole.returncode == 0, err[-1500:]
    total = _count(tmp_path / "whole" / "results.sqlite")
    cut = tmp_path / "cut"
    for at in (1, total // 2, total - 2):
        p = _start(cut, *runs, start_new_session=True)
        _wait_for_rows(p, cut / "results.sqlite", at)
        workers = _children(p.pid)
        if group:
            os.killpg(p.pid, signal.SIGKILL)  # the whole job, as a closed terminal would
        else:
            p.kill()  # the parent only
        p.wait(timeout=30)
        assert _gone(workers) == []
        assert at <= _count(cut / "results.sqlite") < total
    again = _start(cut, *runs)
    _, err = again.communicate(timeout=600)
    assert again.returncode == 0, err[-1500:]
    with sqlite3.connect(cut / "results.sqlite") as c:
        keys = c.execute("SELECT method, scene, object, motion, run, config_hash FROM episodes").fetchall()
    assert len(keys) == len(set(keys)) == total
    assert _tables_files(cut) == _tables_files(tmp_path / "whole")
