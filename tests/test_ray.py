"""bench.tables --ray: the same rows as the local pool, and a worker killed mid-episode is retried."""

import json
import os
import pathlib
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time

import pytest

pytest.importorskip("ray")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TINY = ["--all", "--preset", "smoke", "--only", "method=rw,method=to,scene=studio,object=jug", "--workers", "2",
        "--quiet"]


def _tables(out, *extra):
    return subprocess.Popen([sys.executable, "-m", "bench.tables", *TINY, "--out", str(out), *extra], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _rows(out) -> dict:
    """key -> (figures without the timings, curve) of every stored episode."""
    with sqlite3.connect(out / "results.sqlite") as c:
        rows = c.execute("SELECT method, scene, object, motion, run, metrics, curve FROM episodes").fetchall()
    got = {}
    for *key, metrics, curve in rows:
        m = json.loads(metrics)
        m.pop("ms_per_step")
        assert tuple(key) not in got
        got[tuple(key)] = (m, json.loads(curve))
    return got


def test_ray_tasks_store_the_same_rows_as_the_local_pool(tmp_path):
    ray_run, pool_run = _tables(tmp_path / "ray", "--ray"), _tables(tmp_path / "pool")
    for proc in (ray_run, pool_run):
        _, err = proc.communicate(timeout=600)
        assert proc.returncode == 0, err[-2000:]
    ray_rows, pool_rows = _rows(tmp_path / "ray"), _rows(tmp_path / "pool")
    assert len(ray_rows) == 4 and ray_rows == pool_rows


def _task_pids() -> list[int]:
    ps = subprocess.run(["ps", "-eo", "pid=,args="], capture_output=True, text=True).stdout
    return [int(line.split()[0]) for line in ps.splitlines() if "ray::run_task" in line]


def test_a_ray_worker_killed_mid_episode_is_retried_and_every_episode_is_stored_once(tmp_path):
    proc = _tables(tmp_path, "--ray")
    killed = None
    deadline = time.monotonic() + 300
    while killed is None and proc.poll() is None and time.monotonic() < deadline:
        pids = _task_pids()
        if pids:
            killed = pids[0]
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.05)
    _, err = proc.communicate(timeout=600)
    assert killed is not None, "no Ray task was seen running"
    assert proc.returncode == 0, err[-2000:]
    assert len(_rows(tmp_path)) == 4  # each once (the helper refuses a duplicate key)


def _ray_node(*args):
    """A Ray node run with --block in its own process group, so that the test stops exactly its own
    nodes (``ray stop`` would stop every Ray process on the machine)."""
    ray_bin = os.path.join(os.path.dirname(sys.executable), "ray")
    return subprocess.Popen([ray_bin, "start", "--block", "--disable-usage-stats", "--num-cpus=1", *args], cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)


def _stop(proc) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)


def test_a_two_node_cluster_started_here_runs_the_episodes_with_the_local_pools_rows(tmp_path):
    """`ray start --head`, a second node joining it with `ray start --address`, one CPU each: two
    episodes at a time can only run on the two nodes, and the rows are the local pool's."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"127.0.0.1:{port}"
    record = pathlib.Path(tempfile.gettempdir()) / "ray" / "ray_current_cluster"  # where `ray start` notes its head
    before = record.read_bytes() if record.exists() else None
    nodes = [_ray_node("--head", f"--port={port}", "--include-dashboard=false")]
    try:
        time.sleep(3)
        nodes.append(_ray_node(f"--address={address}"))
        check = subprocess.run(
            [sys.executable, "-c", "import ray, time\n"
             f"ray.init(address='{address}', log_to_driver=False)\n"
             "for _ in range(120):\n"
             "    alive = [n for n in ray.nodes() if n['Alive']]\n"
             "    if len(alive) == 2: break\n"
             "    time.sleep(0.5)\n"
             "print(len(alive), sum(n['Resources'].get('CPU', 0) for n in alive))"],
            capture_output=True, text=True, timeout=180)
        assert check.stdout.split() == ["2", "2.0"], check.stderr[-1500:]
        cluster, pool = _tables(tmp_path / "cluster", "--ray", address), _tables(tmp_path / "pool")
        for proc in (cluster, pool):
            _, err = proc.communicate(timeout=600)
            assert proc.returncode == 0, err[-2000:]
    finally:
        for n in reversed(nodes):
            _stop(n)
        if before is None:  # the stopped head's address would send a later ray.init() to a dead cluster
            record.unlink(missing_ok=True)
        else:
            record.write_bytes(before)
    rows = _rows(tmp_path / "cluster")
    assert len(rows) == 4 and rows == _rows(tmp_path / "pool")
