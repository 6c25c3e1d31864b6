"""The fault campaign: bad input and faults of the environment, each with the outcome we promise.

    python -m bench.faults                 # run every case, print the table, exit 1 if one fails
    python -m bench.faults --markdown F    # also write the table as Markdown to F (docs/faults.md's)

A case provokes one fault through a command-line tool (run in this process, its exit status
and stderr captured) or the public API, and checks the outcome: for a tool, exit status 2,
one line on stderr naming the problem, no traceback and, where it says so, nothing written
and every file it was given left byte-identical; for the API, the named exception with a
message that says what is valid, or the documented fallback. ``tests/test_faults.py`` runs
every case. The signal and lock cases that need a second process are tests of their own
there (SIGTERM, a killed parent, two runs into one folder, the Ray timeout).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import hashlib
import io
import os
import pathlib
import re
import shutil
import sqlite3
import sys
import tempfile
from collections.abc import Callable

import numpy as np

TINY = ["--preset", "smoke", "--only", "method=rw,scene=studio,object=jug,motion=bb", "--quiet"]


@dataclasses.dataclass(frozen=True)
class Case:
    """One fault: what is given, what must happen, and how to provoke and judge it."""

    area: str  # the tool or API it goes through
    given: str  # the bad input or fault, in words
    expected: str  # the promised outcome, in words
    check: Callable[[pathlib.Path], str | None]  # given a scratch folder: None if the outcome holds, else what happened


@dataclasses.dataclass(frozen=True)
class Outcome:
    case: Case
    observed: str
    ok: bool


# -- running a tool in this process


@dataclasses.dataclass(frozen=True)
class Ran:
    status: int
    stdout: str
    stderr: str


def tool(main: Callable, argv: list[str]) -> Ran:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            status = main(argv)
        except SystemExit as e:  # argparse's own refusals
            status = e.code if isinstance(e.code, int) else 2
    return Ran(int(status or 0), out.getvalue(), err.getvalue())


def _tables(argv):
    from bench.tables import main

    return tool(main, argv)


def _episode(argv):
    from bench.episode import main

    return tool(main, argv)


def _sim(argv):
    from pz.sim.__main__ import main

    return tool(main, argv)


def _digest(path: pathlib.Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest() if path.is_file() else "absent"


def refused(run: Callable[[list[str]], Ran], argv: list[str], message: str, untouched=(), absent=()):
    """A check: the tool exits 2 with one line matching ``message``, no traceback, the files in
    ``untouched`` byte-identical and the paths in ``absent`` not created."""

    def check(tmp: pathlib.Path) -> str | None:
        args = [a.replace("{tmp}", str(tmp)) for a in argv]
        before = {p: _digest(tmp / p) for p in untouched}
        r = run(args)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip() and not ln.startswith("[Taichi]")]
        if r.status != 2:
            return f"exit {r.status}: {' | '.join(lines[-2:])[:200]}"
        if "Traceback" in r.stderr:
            return "a traceback"
        if not lines or not re.search(message, lines[-1]):
            return f"message {lines[-1][:200] if lines else '(none)'!r}"
        changed = [p for p in untouched if _digest(tmp / p) != before[p]]
        if changed:
            return f"changed {changed}"
        made = [p for p in absent if (tmp / p).exists()]
        if made:
            return f"wrote {made}"
        return None

    return check


def raises(make: Callable[[pathlib.Path], object], exc: type | tuple, message: str):
    """A check: ``make(tmp)`` raises ``exc`` with a message matching ``message``."""

    def check(tmp: pathlib.Path) -> str | None:
        try:
            got = make(tmp)
        except exc as err:
            return None if re.search(message, str(err)) else f"{type(err).__name__}: {str(err)[:200]}"
        except Exception as err:  # noqa: BLE001 - a campaign reports every outcome
            return f"{type(err).__name__}: {str(err)[:200]}"
        return f"accepted, returned {type(got).__name__}"

    return check


# -- scratch files


def _store(tmp: pathlib.Path) -> pathlib.Path:
    """A results store in tmp/s with one real row (run once per campaign, then copied)."""
    src = _fixture_store()
    (tmp / "s").mkdir(exist_ok=True)
    shutil.copy(src, tmp / "s" / "results.sqlite")
    return tmp / "s" / "results.sqlite"


_FIXTURE: dict = {}


def _fixture_store() -> pathlib.Path:
    if "db" not in _FIXTURE:
        d = pathlib.Path(tempfile.mkdtemp(prefix="pz-faults-"))
        r = _tables([*TINY, "--workers", "1", "--table", "1", "--out", str(d)])
        if r.status != 0:
            raise RuntimeError(f"the campaign's fixture run failed: {r.stderr[-500:]}")
        with sqlite3.connect(d / "results.sqlite") as c:  # one file, no write-ahead log beside it
            c.execute("PRAGMA wal_checkpoint(TRUNCATE)")
            c.execute("PRAGMA journal_mode=DELETE")
        _FIXTURE["db"] = d / "results.sqlite"
    return _FIXTURE["db"]


def _with_store(edit: Callable[[pathlib.Path], None]):
    def prepare(tmp: pathlib.Path) -> None:
        edit(_store(tmp))

    return prepare


def _then(prepare: Callable[[pathlib.Path], None], check: Callable[[pathlib.Path], str | None]):
    def run(tmp: pathlib.Path) -> str | None:
        prepare(tmp)
        return check(tmp)

    return run


def _corrupt_row(db: pathlib.Path) -> None:
    with sqlite3.connect(db) as c:
        c.execute("UPDATE episodes SET metrics = '{\"coverage\": 1' WHERE rowid = (SELECT MIN(rowid) FROM episodes)")


def _truncate(db: pathlib.Path) -> None:
    data = db.read_bytes()
    db.write_bytes(data[: len(data) // 3])


def _foreign(db: pathlib.Path) -> None:
    db.unlink()
    with sqlite3.connect(db) as c:
        c.execute("CREATE TABLE invoices (id INTEGER, total REAL)")


def _garbage(db: pathlib.Path) -> None:
    db.write_bytes(b"these are not the results you are looking for\n" * 20)


def _toml(tmp: pathlib.Path, text: str) -> None:
    (tmp / "c.toml").write_text(text)


def _mesh(tmp: pathlib.Path, name: str, text: str) -> None:
    (tmp / name).write_text(text)


# -- API cases


def _camera(**kw):
    from render import Camera

    args = dict(K=np.array([[100.0, 0, 32], [0, 100.0, 32], [0, 0, 1]]), T_cam_world=np.eye(4), width=64, height=64)
    args.update(kw)
    return Camera(**args)


def _frame(rgb=None, depth=None, mask=None):
    from pz.mapper import ObjectMapper as Mapper

    m = Mapper()
    h = w = 32
    K = np.array([[40.0, 0, 15.5], [0, 40.0, 15.5], [0, 0, 1]])
    rgb = np.full((h, w, 3), 128, np.uint8) if rgb is None else rgb
    depth = np.full((h, w), 1.5, np.float32) if depth is None else depth
    mask = np.zeros((h, w), bool) if mask is None else mask
    return m.step(0, rgb, depth, mask, K, np.eye(4))


def _blob() -> np.ndarray:
    m = np.zeros((32, 32), bool)
    m[8:24, 8:24] = True
    return m


def _ekf_update(R):
    from graphs import LieEKF

    e = LieEKF()
    e.initialise(np.eye(4))
    e.predict()
    return e.update(np.eye(4), R)


def _world(tmp, **motion):
    from pz.sim import MotionConfig, SimConfig, World

    return World(SimConfig(scene="studio", object="crate", motion=MotionConfig(**motion)))


_WORLD: dict = {}


def _reset(seed):
    from pz.sim import SimConfig, World

    if "w" not in _WORLD:
        _WORLD["w"] = World(SimConfig(scene="studio", object="jug"))
    return _WORLD["w"].reset(seed)


def _detect_fallback(tmp, depth=None, mask=None) -> str | None:
    step = _frame(depth=depth, mask=mask if mask is not None else _blob())
    return None if not step.detected else "a frame without usable depth counted as a detection"


def _unreachable(tmp) -> str | None:
    from pz.planning import PlanningMap, plan_path
    from pz.sim import AgentConfig
    from pz.sim.scenes import load_scene

    scene = load_scene("studio")
    m = PlanningMap(scene.occupancy, AgentConfig())
    occ = scene.occupancy
    iy, ix = np.argwhere(occ.occupied)[0]
    wall = occ.centres(np.array(ix), np.array(iy))
    free = np.argwhere(~occ.occupied)
    start = occ.centres(np.array(free[len(free) // 2][1]), np.array(free[len(free) // 2][0]))
    got = plan_path(m, start, wall, seed=0)
    return None if got is None else "a path into a wall"


def _full_disk(tmp) -> str | None:
    from bench.store import EpisodeKey, ResultsStore, StoreError

    db = _store(tmp)
    with ResultsStore(db) as s:
        before = len(s.rows())
        s._conn.execute("PRAGMA max_page_count = " + str(s._conn.execute("PRAGMA page_count").fetchone()[0]))
        key = EpisodeKey(method="rw", scene="studio", object="jug", motion="sg", run=9, config_hash="x")
        try:
            s.put(key, {"coverage": 1.0, "blob": "x" * 200_000}, [0.0] * 10, "v", "p")
        except StoreError as err:
            if "disk" not in str(err) and "full" not in str(err):
                return f"StoreError without the reason: {err}"
        else:
            return "the write into a full file was reported as done"
    with ResultsStore(db) as s:
        return None if len(s.rows()) == before else "rows lost"


def _readonly_report(tmp) -> str | None:
    """--no-run on a store in a folder this process cannot write: the tables print, nothing is written."""
    db = _store(tmp)
    folder = db.parent
    digest = _digest(db)
    with read_only(folder) as ok:
        if not ok:
            return "skip: this machine cannot make a folder read-only for this user"
        r = _tables([*TINY, "--no-run", "--out", str(folder)])
        names = sorted(os.listdir(folder))
    if r.status != 0 or "Table 1" not in r.stdout:
        return f"exit {r.status}: {r.stderr.strip().splitlines()[-1:] if r.stderr.strip() else ''}"
    if names != ["results.sqlite"] or _digest(db) != digest:
        return f"folder now holds {names}"
    return None


def _readonly_run(tmp) -> str | None:
    db = _store(tmp)
    digest = _digest(db)
    with read_only(db.parent) as ok:
        if not ok:
            return "skip: this machine cannot make a folder read-only for this user"
        r = _tables([*TINY, "--workers", "1", "--out", str(db.parent)])
    last = r.stderr.strip().splitlines()[-1] if r.stderr.strip() else ""
    if r.status != 2 or "Traceback" in r.stderr or not re.search(r"cannot write|read-only", last):
        return f"exit {r.status}: {last[:200]}"
    return None if _digest(db) == digest else "the store changed"


@contextlib.contextmanager
def read_only(folder: pathlib.Path):
    """Make ``folder`` and its files unwritable for this process: by permissions, or, for root
    (whom permissions do not stop), by the immutable attribute; yields False where neither works."""
    import subprocess

    paths = [folder, *folder.iterdir()]
    if os.geteuid() != 0:
        modes = {p: p.stat().st_mode for p in paths}
        for p in paths:
            p.chmod(0o555 if p.is_dir() else 0o444)
        try:
            yield True
        finally:
            for p, m in modes.items():
                p.chmod(m)
        return
    done = subprocess.run(["chattr", "+i", *map(str, paths)], capture_output=True).returncode == 0 \
        if shutil.which("chattr") else False
    try:
        yield done and not os.access(folder, os.W_OK)
    finally:
        if done:
            subprocess.run(["chattr", "-i", *map(str, paths)], capture_output=True)


def cases() -> list[Case]:
    from graphs.base import ModelConfig
    from pz.config import ConfigError
    from pz.sim import CameraConfig, MotionConfig
    from pz.sim.mesh import MeshLoadError
    from pz.sim.objects import load_object

    db = "s/results.sqlite"
    out = ["--out", "{tmp}/s"]
    T = "bench.tables"
    S = "pz.sim demo"
    demo = ["demo", "--steps", "2", "--width", "32", "--out", "{tmp}/d"]
    c = [
        Case(T, "--preset tiny (unknown)", "exit 2, lists the presets",
             refused(_tables, ["--preset", "tiny", *out], r"smoke, default, wide, paper", absent=["s"])),
        Case(T, "--set episode.stepz=3 (unknown key)", "exit 2, names the key and the valid ones",
             refused(_tables, [*TINY, "--set", "episode.stepz=3", *out], r"episode\.stepz.*valid", absent=["s"])),
        Case(T, "--set episode.steps=many (wrong type)", "exit 2, says an integer is wanted",
             refused(_tables, [*TINY, "--set", "episode.steps=many", *out], r"integer", absent=["s"])),
        Case(T, "--set sim.camera.near=5 --set sim.camera.far=1", "exit 2: near < far",
             refused(_tables, [*TINY, "--set", "sim.camera.near=5", "--set", "sim.camera.far=1", *out],
                     r"near < far", absent=["s"])),
        Case(T, "--set estimator.ekf.model.r=[-1e-3,...] (negative variance)", "exit 2: r[0] must be > 0",
             refused(_tables, [*TINY, "--set", "estimator.ekf.model.r=[-1e-3,1e-3,1e-3,1e-3,1e-3,1e-3]", *out],
                     r"r\[0\] must be > 0", absent=["s"])),
        Case(T, "--set seed=1.5", "exit 2: the seed is an integer",
             refused(_tables, [*TINY, "--set", "seed=1.5", *out], r"seed.*integer", absent=["s"])),
        Case(T, "--methods greedy", "exit 2, lists the methods",
             refused(_tables, [*TINY[:2], "--methods", "greedy", *out], r"rw, ris, to, paparazzo", absent=["s"])),
        Case(T, "--scenes mars", "exit 2, lists the design's scenes",
             refused(_tables, ["--preset", "smoke", "--scenes", "mars", *out], r"studio", absent=["s"])),
        Case(T, "--only planet=x", "exit 2, lists the keys",
             refused(_tables, ["--preset", "smoke", "--only", "planet=x", *out], r"method, scene, object, motion",
                     absent=["s"])),
        Case(T, "--only method=to with --methods rw", "exit 2: give one of them",
             refused(_tables, ["--preset", "smoke", "--only", "method=to", "--methods", "rw", *out], r"give one",
                     absent=["s"])),
        Case(T, "--workers 0", "exit 2: at least 1",
             refused(_tables, [*TINY, "--workers", "0", *out], r"at least 1", absent=["s"])),
        Case(T, "--runs 0", "exit 2: at least one run",
             refused(_tables, [*TINY, "--runs", "0", *out], r"run", absent=["s"])),
        Case(T, "--table 7", "exit 2 (argparse), lists the tables",
             refused(_tables, [*TINY, "--table", "7", *out], r"1, 2, sg|'1', '2', 'sg'", absent=["s"])),
        Case(T, "--config missing.toml", "exit 2, names the file",
             refused(_tables, [*TINY, "--config", "{tmp}/missing.toml", *out], r"missing\.toml", absent=["s"])),
        Case(T, "--config with malformed TOML", "exit 2, names the file and the line",
             _then(lambda t: _toml(t, "[episode\nsteps = 3\n"),
                   refused(_tables, [*TINY, "--config", "{tmp}/c.toml", *out], r"c\.toml", absent=["s"]))),
        Case(T, "--config with an unknown table", "exit 2, names the key",
             _then(lambda t: _toml(t, "[planets]\nmars = 1\n"),
                   refused(_tables, [*TINY, "--config", "{tmp}/c.toml", *out], r"planets", absent=["s"]))),
        Case(T, "--fresh --no-run", "exit 2 before anything moves; the store and tables stay",
             _then(_with_store(lambda db: None),
                   refused(_tables, [*TINY, "--fresh", "--no-run", *out], r"--fresh.*--no-run", untouched=[db]))),
        Case(T, "--ray not-an-address", "exit 2: HOST:PORT wanted; no store made",
             refused(_tables, [*TINY, "--ray", "not-an-address", *out], r"HOST:PORT", absent=["s"])),
        Case(T, "--ray 127.0.0.1:1 (nothing listens)", "exit 2 within the connect timeout; no store made",
             refused(_tables, [*TINY, "--ray", "127.0.0.1:1", *out], r"no Ray cluster answers", absent=["s"])),
        Case(T, "--out naming a file", "exit 2: a folder is wanted",
             _then(lambda t: (t / "afile").write_text("x"),
                   refused(_tables, [*TINY, "--out", "{tmp}/afile"], r"is a file", untouched=["afile"]))),
        Case(T, "results.sqlite is a folder", "exit 2, names it",
             _then(lambda t: (t / "s" / "results.sqlite").mkdir(parents=True),
                   refused(_tables, [*TINY, *out], r"is a folder"))),
        Case(T, "results.sqlite is not a database", "exit 2; the file left byte-identical",
             _then(_with_store(_garbage), refused(_tables, [*TINY, *out], r"not a usable results", untouched=[db]))),
        Case(T, "results.sqlite truncated to a third", "exit 2; the file left byte-identical",
             _then(_with_store(_truncate), refused(_tables, [*TINY, *out], r"not a usable results", untouched=[db]))),
        Case(T, "results.sqlite of another program", "exit 2; the file left byte-identical",
             _then(_with_store(_foreign), refused(_tables, [*TINY, *out], r"not a results store", untouched=[db]))),
        Case(T, "a stored row's metrics are not JSON (--no-run)", "exit 2, names the row and how to drop it; "
                                                                  "file unchanged",
             _then(_with_store(_corrupt_row),
                   refused(_tables, [*TINY, "--no-run", *out], r"row of rw studio jug .*corrupt.*DELETE",
                           untouched=[db]))),
        Case(T, "--no-run on a store in a read-only folder", "exit 0: the tables print, a warning, nothing written",
             _readonly_report),
        Case(T, "a run into a read-only folder", "exit 2: cannot write; the store unchanged", _readonly_run),
        Case(T, "--reconstruction studio,robot,bb (a pair the default preset does not run)",
             "exit 2, lists the preset's pairs",
             refused(_tables, ["--preset", "default", "--reconstruction", "studio,robot,bb", *out], r"does not run",
                     absent=["s"])),
        Case(T, "--reconstruction studio", "exit 2: SCENE,OBJECT,MOTION[,RUN]",
             refused(_tables, [*TINY, "--reconstruction", "studio", *out], r"SCENE,OBJECT,MOTION", absent=["s"])),
        Case("bench.store", "a write into a full file (max_page_count reached)",
             "StoreError naming the reason; the rows stored before are kept", _full_disk),
        Case(S, "--scene nowhere", "exit 2, lists the scenes",
             refused(_sim, [*demo, "--scene", "nowhere"], r"built-in scenes", absent=["d"])),
        Case(S, "--object teapot", "exit 2, lists the objects",
             refused(_sim, [*demo, "--object", "teapot"], r"built-in objects", absent=["d"])),
        Case(S, "--object missing.ply", "exit 2: not found",
             refused(_sim, [*demo, "--object", "{tmp}/missing.ply"], r"not found", absent=["d"])),
        Case(S, "--object a malformed OBJ", "exit 2: no triangles",
             _then(lambda t: _mesh(t, "bad.obj", "garbage\n"),
                   refused(_sim, [*demo, "--object", "{tmp}/bad.obj"], r"no triangles", absent=["d"]))),
        Case(S, "--object a mesh whose faces all have zero area", "exit 2: zero area",
             _then(lambda t: _mesh(t, "flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n"),
                   refused(_sim, [*demo, "--object", "{tmp}/flat.obj"], r"zero area", absent=["d"]))),
        Case(S, "--object a mesh with NaN vertices", "exit 2: NaN",
             _then(lambda t: _mesh(t, "nan.obj", "v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n"),
                   refused(_sim, [*demo, "--object", "{tmp}/nan.obj"], r"NaN", absent=["d"]))),
        Case(S, "--steps -5", "exit 2: 0 or more", refused(_sim, [*demo, "--steps", "-5"], r"0 or more",
                                                            absent=["d"])),
        Case(S, "--width 1", "exit 2: width in [2, 4096]",
             refused(_sim, [*demo, "--width", "1"], r"width must be in \[2, 4096\]", absent=["d"])),
        Case(S, "--seed -1", "exit 2: non-negative", refused(_sim, [*demo, "--seed", "-1"], r"non-negative",
                                                              absent=["d"])),
        Case(S, "--motion zigzag", "exit 2 (argparse), lists the motions",
             refused(_sim, [*demo, "--motion", "zigzag"], r"bb", absent=["d"])),
        Case(S, "--out naming a file", "exit 2: a folder is wanted",
             _then(lambda t: (t / "afile").write_text("x"),
                   refused(_sim, [*demo[:-1], "{tmp}/afile"], r"is a file", untouched=["afile"]))),
        Case("pz.sim.CameraConfig", "near=5, far=1", "ValueError: need 0 < near < far",
             raises(lambda t: CameraConfig(near=5, far=1), ValueError, r"near < far")),
        Case("render.Camera", "NaN in K", "ValueError: NaN", raises(lambda t: _camera(K=np.full((3, 3), np.nan)),
                                                                  ValueError, r"NaN")),
        Case("render.Camera", "NaN in T_cam_world", "ValueError: NaN",
             raises(lambda t: _camera(T_cam_world=np.full((4, 4), np.nan)), ValueError, r"NaN")),
        Case("render.Camera", "negative focal length", "ValueError: focal lengths must be positive",
             raises(lambda t: _camera(K=np.diag([-100.0, -100.0, 1.0])), ValueError, r"focal lengths")),
        Case("render.Camera", "T_cam_world scaled by 2 (not rigid)", "ValueError: not a rotation",
             raises(lambda t: _camera(T_cam_world=np.diag([2.0, 2.0, 2.0, 1.0])), ValueError, r"not a rotation")),
        Case("graphs.ModelConfig", "r negative", "ValueError: r[0] must be > 0",
             raises(lambda t: ModelConfig(r=(-1e-3,) * 6), ValueError, r"r\[0\] must be > 0")),
        Case("graphs.LieEKF.update", "R = -1e-3 I", "ValueError: positive definite",
             raises(lambda t: _ekf_update(-1e-3 * np.eye(6)), ValueError, r"positive definite")),
        Case("graphs.LieEKF.update", "R with NaN", "ValueError: NaN",
             raises(lambda t: _ekf_update(np.full((6, 6), np.nan)), ValueError, r"NaN")),
        Case("pz.sim.MotionConfig", "step_m = -0.1", "ConfigError: step_m must be > 0",
             raises(lambda t: MotionConfig(step_m=-0.1), ConfigError, r"step_m must be > 0")),
        Case("pz.sim.World", "MotionConfig(step_m=2.5): steps through walls", "ConfigError: longer than the "
                                                                              "collision test can follow",
             raises(lambda t: _world(t, step_m=2.5), ConfigError, r"collision test can follow")),
        Case("pz.sim.World", "cbb with speed_range up to 1 m per step", "ConfigError: longer than the collision "
                                                                        "test can follow",
             raises(lambda t: _world(t, kind="cbb", speed_range=(0.5, 1.0)), ConfigError, r"can follow")),
        Case("pz.sim.World.reset", "seed None", "ConfigError: a non-negative integer",
             raises(lambda t: _reset(None), ConfigError, r"non-negative integer")),
        Case("pz.sim.World.reset", "seed 1.5", "ConfigError: a non-negative integer",
             raises(lambda t: _reset(1.5), ConfigError, r"non-negative integer")),
        Case("pz.mapper.ObjectMapper.step", "float RGB in [0, 1]", "ValueError: uint8 wanted, with the conversion",
             raises(lambda t: _frame(rgb=np.full((32, 32, 3), 0.5)), ValueError, r"uint8.*\* 255")),
        Case("pz.mapper.ObjectMapper.step", "uint16 depth in millimetres", "ValueError: metres wanted, with the "
                                                                     "conversion",
             raises(lambda t: _frame(depth=np.full((32, 32), 1500, np.uint16)), ValueError, r"metres.*/ 1000")),
        Case("pz.mapper.ObjectMapper.step", "T_world_cam with NaN", "ValueError: NaN",
             raises(lambda t: _frame_with_pose(np.full((4, 4), np.nan)), ValueError, r"NaN")),
        Case("pz.mapper.ObjectMapper.step", "an empty mask", "fallback: not detected (the policy searches)",
             lambda t: _detect_fallback(t, mask=np.zeros((32, 32), bool))),
        Case("pz.mapper.ObjectMapper.step", "all depth NaN under the mask", "fallback: not detected",
             lambda t: _detect_fallback(t, depth=np.full((32, 32), np.nan, np.float32))),
        Case("pz.sim.load_object", "a PLY file that is text garbage", "MeshLoadError",
             raises(lambda t: (_mesh(t, "bad.ply", "ply\nnonsense\n"), load_object(str(t / "bad.ply")))[1],
                    MeshLoadError, r"bad\.ply")),
        Case("pz.planning.plan_path", "a goal inside a wall", "fallback: None (the planner drops that view)",
             _unreachable),
    ]
    return c + _domain_cases() + _early_cases() + _output_cases() + _store_cases()


# -- the families of issue 38: values outside their domain, failures found before anything is
# written, outputs that must not overwrite, stores read as they are

DOMAIN = [  # --set that used to run and print numbers that measured nothing, and what is refused now
    ("episode.tau=inf", r"episode\.tau must be in \(0, 0\.1\]"),
    ("episode.tau=0.5", r"episode\.tau must be in \(0, 0\.1\]"),
    ("mapper.registration.accept.ordinary.rmse=-1", r"ordinary\.rmse must be >= 0"),
    ("mapper.registration.accept.strict.rmse=nan", r"strict\.rmse must be >= 0, got nan"),
    ("estimator.gate.tau_u=-1", r"gate\.tau_u must be > 0"),
    ("planner.w_eig=nan", r"planner\.w_eig must be >= 0, got nan"),
    ("planner.w_sync=nan", r"planner\.w_sync must be >= 0, got nan"),
    ("sim.agent.radius=-1", r"agent\.radius must be > 0"),
    ("sim.agent.forward_m=0", r"agent\.forward_m must be > 0"),
    ("sim.lighting.ambient=nan", r"lighting\.ambient must be in \[0, 1\]"),
    ("sim.depth_noise.base=-0.001", r"depth_noise\.base must be >= 0"),
    ("sim.camera.width=100000", r"camera\.width must be in \[2, 4096\]"),
    ("seed=-1", r"seed must be >= 0"),
    ("mapper.cloud_voxel=0", r"cloud_voxel must be in \[0\.001, 0\.1\]"),
    ("mapper.registration.threads=-1", r"threads must be >= 1"),
    ("sim.init.max_tries=0", r"max_tries must be >= 1"),
    ("sim.init.distance_range=[2.5, 1.0]", r"distance_range must be ordered"),
]


def _domain_cases() -> list[Case]:
    out = ["--out", "{tmp}/s"]
    c = [Case("bench.tables", f"--set {item}", "exit 2 naming the key and its range; nothing written",
              refused(_tables, [*TINY, "--set", item, *out], message, absent=["s"])) for item, message in DOMAIN]
    c.append(Case("bench.tables", "--set planner.w_eig=0 --set planner.w_sync=0", "exit 2: not both 0",
                  refused(_tables, [*TINY, "--set", "planner.w_eig=0", "--set", "planner.w_sync=0", *out],
                          r"cannot both be 0", absent=["s"])))
    c.append(Case("bench.tables", "a 16 px camera (the object is never detected)",
                  "exit 0; the tables say 'not detected', not 0.00 / inf / 0.00", _undetected))
    return c


def _undetected(tmp: pathlib.Path) -> str | None:
    r = _tables([*TINY, "--workers", "1", "--set", "sim.camera.width=16", "--set", "sim.camera.height=16",
                 "--out", str(tmp / "s")])
    if r.status != 0:
        return f"exit {r.status}"
    line = next((ln for ln in (tmp / "s" / "table1.md").read_text().splitlines() if ln.startswith("| BB | RW |")), "")
    return None if "not detected" in line and "inf" not in line else f"tabled as {line[:120]!r}"


def _user_mesh(tmp: pathlib.Path, name: str, text: str | None) -> None:
    """A configuration whose one object is the user's mesh ``name`` (written with ``text`` unless None)."""
    if text is not None:
        (tmp / name).write_text(text)
    (tmp / "c.toml").write_text(f'[objects.thing]\npath = "{tmp / name}"\n[design]\nscenes = ["studio"]\n'
                                f'objects = ["thing"]\n')


PYRAMID = ("v 0 0 0\nv 0.4 0 0\nv 0.4 0.4 0\nv 0 0.4 0\nv 0.2 0.2 0.5\n"
           "f 1 2 5\nf 2 3 5\nf 3 4 5\nf 4 1 5\nf 1 3 2\nf 1 4 3\n")


def _early_cases() -> list[Case]:
    T, out = "bench.tables", ["--out", "{tmp}/s"]
    run = ["--preset", "smoke", "--config", "{tmp}/c.toml", "--only", "method=rw,motion=bb", "--workers", "1",
           "--quiet", *out]
    meshes = [
        ("a user mesh that does not exist", "missing.obj", None, r"not found"),
        ("a user mesh with a NaN vertex", "nan.obj", PYRAMID.replace("v 0.2 0.2 0.5", "v 0.2 0.2 nan"), r"NaN"),
        ("a user mesh 100 times too large (scale 100)", "huge.obj", PYRAMID.replace("0.4", "40").replace("0.5", "50"),
         r"implausible"),
        ("a user mesh with a face index out of range", "badface.obj", PYRAMID + "f 1 2 9\n",
         r"out of range|no triangles"),
        ("a user mesh in an unsupported format (.stl)", "thing.stl", "solid x\nendsolid x\n", r"unsupported"),
    ]
    c = [Case(T, given, "exit 2 naming the file, before the store, the lock or a file exists",
              _then(lambda t, n=name, x=text: _user_mesh(t, n, x), refused(_tables, run, message, absent=["s"])))
         for given, name, text, message in meshes]
    c.append(Case(T, "--set sim.init.distance_range=[40, 50] (no start fits the room)",
                  "exit 2 before the store, the lock or a file exists",
                  refused(_tables, [*TINY, "--set", "sim.init.distance_range=[40.0, 50.0]", *out], r"could not place",
                          absent=["s"])))
    return c


def _output_cases() -> list[Case]:
    E = "bench.episode"
    ep = ["studio", "jug", "bb", "rw", "--preset", "smoke", "--quiet"]
    db = "s/results.sqlite"
    return [
        Case(E, "--rerun OUT/results.sqlite (the results store)", "exit 2: must end in .rrd; the store byte-identical",
             _then(_with_store(lambda d: None),
                   refused(_episode, [*ep, "--rerun", "{tmp}/" + db], r"must end in \.rrd", untouched=[db]))),
        Case(E, "--rerun onto an existing .rrd", "exit 2: exists, give --force; the file byte-identical",
             _then(lambda t: (t / "old.rrd").write_bytes(b"an earlier recording"),
                   refused(_episode, [*ep, "--rerun", "{tmp}/old.rrd"], r"exists; give --force",
                           untouched=["old.rrd"]))),
        Case(E, "--video x.avi into a folder that does not exist", "exit 2 before the episode; nothing made",
             refused(_episode, [*ep, "--video", "{tmp}/no/x.avi"], r"must end in", absent=["no"])),
        Case("bench.tables", "--reconstruction ... --rerun OUT/results.sqlite",
             "exit 2 before anything runs; the store byte-identical",
             _then(_with_store(lambda d: None),
                   refused(_tables, [*TINY, "--reconstruction", "studio,jug,bb", "--rerun", "{tmp}/" + db,
                                     "--out", "{tmp}/s"], r"must end in \.rrd", untouched=[db]))),
    ]


def _metrics(text: str, curve: str = "[1.0]"):
    def edit(db: pathlib.Path) -> None:
        with sqlite3.connect(db) as c:
            c.execute("UPDATE episodes SET metrics = ?, curve = ?", (text, curve))

    return edit


def _edit_config(tmp: pathlib.Path) -> None:
    _store(tmp)
    r = _tables([*TINY, "--workers", "1", "--table", "1", "--out", str(tmp / "s")])  # writes the config file
    if r.status != 0:
        raise RuntimeError(r.stderr[-300:])
    for f in (tmp / "s").glob("config-*.toml"):
        f.write_text(f.read_text().replace("steps = 20", "steps = 21"))


def _store_cases() -> list[Case]:
    T, out = "bench.tables", ["--out", "{tmp}/s"]
    db = "s/results.sqlite"
    nr = [*TINY, "--no-run", *out]
    return [
        Case(T, "--no-run with results.sqlite deleted", "exit 2: does not exist; the tables untouched",
             _then(lambda t: (_store(t).unlink(), (t / "s" / "table1.md").write_text("numbers")),
                   refused(_tables, nr, r"does not exist", untouched=["s/table1.md"]))),
        Case(T, "--no-run with results.sqlite a link to /dev/null", "exit 2: not a regular file",
             _then(lambda t: (t / "s").mkdir() or (t / "s" / "results.sqlite").symlink_to("/dev/null"),
                   refused(_tables, nr, r"not a regular file"))),
        Case(T, "--no-run --out a folder that does not exist", "exit 2; the folder is not created",
             refused(_tables, nr, r"does not exist", absent=["s"])),
        Case(T, "a run whose config-HASH.toml was edited", "exit 2 naming the file; it and the store untouched",
             _then(_edit_config, refused(_tables, [*TINY, "--workers", "1", *out], r"not the configuration of hash",
                                         untouched=[db]))),
        Case(T, "--no-run on a row with metrics '{}'", "exit 2 naming the row; the store untouched",
             _then(_with_store(_metrics("{}")), refused(_tables, nr, r"rw studio jug bb.*coverage", untouched=[db]))),
        Case(T, "--no-run on a row whose coverage is not a number", "exit 2 naming the row",
             _then(_with_store(_metrics('{"coverage": "lots"}')),
                   refused(_tables, nr, r"rw studio jug bb.*'lots'", untouched=[db]))),
        Case(T, "--no-run on a row with an empty curve", "exit 2 naming the row (it is not dropped)",
             _then(_with_store(_metrics('{"coverage": 1.0}', "[]")),
                   refused(_tables, nr, r"rw studio jug bb.*curve is empty", untouched=[db]))),
        Case(T, "--only method=rw --only scene=studio,object=jug,motion=bb", "both narrow: one episode runs",
             _one_episode),
    ]


def _one_episode(tmp: pathlib.Path) -> str | None:
    r = _tables(["--preset", "smoke", "--only", "method=rw", "--only", "scene=studio,object=jug,motion=bb",
                 "--workers", "1", "--quiet", "--table", "1", "--out", str(tmp / "s")])
    if r.status != 0:
        return f"exit {r.status}"
    with sqlite3.connect(tmp / "s" / "results.sqlite") as c:
        n = c.execute("SELECT COUNT(*) FROM episodes").fetchone()[0]
    return None if n == 1 else f"{n} episodes ran"


def _frame_with_pose(T):
    from pz.mapper import ObjectMapper as Mapper

    K = np.array([[40.0, 0, 15.5], [0, 40.0, 15.5], [0, 0, 1]])
    return Mapper().step(0, np.zeros((32, 32, 3), np.uint8), np.ones((32, 32), np.float32), _blob(), K, T)


def run_cases(selected: list[Case] | None = None, progress: bool = True) -> list[Outcome]:
    from tqdm import tqdm

    todo = cases() if selected is None else selected
    outcomes = []
    for case in tqdm(todo, desc="faults", unit="case", disable=not progress):
        with tempfile.TemporaryDirectory(prefix="pz-fault-") as d:
            try:
                why = case.check(pathlib.Path(d))
            except Exception as err:  # noqa: BLE001 - the campaign reports, it does not stop
                why = f"the check itself raised {type(err).__name__}: {err}"
        skipped = why is not None and why.startswith("skip:")
        outcomes.append(Outcome(case, "as expected" if why is None else why, why is None or skipped))
    return outcomes


def markdown(outcomes: list[Outcome]) -> str:
    lines = ["| # | through | input or fault | expected | outcome | verdict |", "|---|---|---|---|---|---|"]
    for i, o in enumerate(outcomes, 1):
        verdict = "skipped" if o.observed.startswith("skip:") else "pass" if o.ok else "FAIL"
        cells = [str(i), f"`{o.case.area}`", o.case.given, o.case.expected, o.observed, verdict]
        lines.append("| " + " | ".join(c.replace("|", "\\|") for c in cells) + " |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.faults", description=__doc__.split("\n\n")[0])
    ap.add_argument("--markdown", metavar="FILE", help="also write the table as Markdown to FILE")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    ap.add_argument("--exclude", action="append", default=[], metavar="TEXT",
                    help="leave out the cases whose input contains TEXT (repeatable)")
    args = ap.parse_args(argv)
    chosen = [c for c in cases() if not any(t in c.given for t in args.exclude)]
    outcomes = run_cases(chosen, progress=not args.quiet)
    table = markdown(outcomes)
    print(table)
    failed = [o for o in outcomes if not o.ok]
    skipped = [o for o in outcomes if o.observed.startswith("skip:")]
    print(f"{len(outcomes)} cases: {len(outcomes) - len(failed) - len(skipped)} as promised, {len(skipped)} skipped, "
          f"{len(failed)} not", file=sys.stderr)
    if args.markdown:
        pathlib.Path(args.markdown).write_text(table)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
