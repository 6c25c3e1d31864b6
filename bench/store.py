"""The results store: one SQLite file, one row per episode, written atomically.

A row is keyed by (method, scene, object, motion, run, config_hash): the episode and the
digest of the configuration that shaped its numbers (``bench.config.Config.config_hash``), so
one file holds the rows of several configurations side by side and a table reads only those of
its own. A row also holds the episode's metrics, its per-step coverage curve, the name of the
run that stored it and the code version. Writing an episode is one transaction, so a crash or
a kill leaves either the whole row or none of it; writing a key that is already stored changes
nothing (a re-run skips what is there and counts nothing twice). The file is in WAL mode, so
readers never block the writer. A file that is not a results database is reported and never
written to; a file of the first schema (keyed by the preset's name) is upgraded in place,
its old table kept as ``episodes_v1``.
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import os
import pathlib
import sqlite3
import time

SCHEMA_VERSION = 2
KEY_FIELDS = ("method", "scene", "object", "motion", "run", "config_hash")

_META = "CREATE TABLE IF NOT EXISTS meta (name TEXT PRIMARY KEY, value TEXT NOT NULL)"
_EPISODES = """
CREATE TABLE IF NOT EXISTS episodes (
    method TEXT NOT NULL, scene TEXT NOT NULL, object TEXT NOT NULL, motion TEXT NOT NULL,
    run INTEGER NOT NULL,
    config_hash TEXT NOT NULL,  -- bench.config.Config.config_hash(method)
    preset TEXT NOT NULL,       -- the name of the run that stored it
    metrics TEXT NOT NULL,      -- JSON object of the episode's figures
    curve TEXT NOT NULL,        -- JSON list: coverage (percent) after each step
    code_version TEXT NOT NULL,
    written REAL NOT NULL,      -- Unix time
    PRIMARY KEY (method, scene, object, motion, run, config_hash)
)
"""
_COLUMNS = ("method", "scene", "object", "motion", "run", "config_hash", "preset", "metrics", "curve", "code_version",
            "written")


class StoreError(RuntimeError):
    """The results file cannot be used as it is; it has been left untouched."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class EpisodeKey:
    """What names one episode: which episode of the protocol, under which configuration."""

    method: str
    scene: str
    object: str
    motion: str
    run: int
    config_hash: str

    def astuple(self) -> tuple:
        return tuple(getattr(self, f) for f in KEY_FIELDS)

    @classmethod
    def from_tuple(cls, values) -> EpisodeKey:
        return cls(**dict(zip(KEY_FIELDS, values, strict=True)))


@dataclasses.dataclass(frozen=True, kw_only=True)
class EpisodeRow:
    """One stored episode."""

    key: EpisodeKey
    preset: str  # the name of the run that stored it
    metrics: dict
    curve: list
    code_version: str
    written: float

    @property
    def config_hash(self) -> str:
        return self.key.config_hash


class ResultsStore:
    """Episodes in a SQLite file at ``path`` (created with its folder if missing).

    ``readonly``: only read, never create or change anything (``--no-run``); a store that is
    missing reads as empty, and one in a folder this process cannot write is opened as an
    immutable file."""

    def __init__(self, path: str | pathlib.Path, readonly: bool = False):
        self.path = pathlib.Path(path)
        self.readonly = readonly
        if self.path.is_dir():
            raise StoreError(f"{self.path} is a folder, not a results file: move it away or choose another "
                             f"output folder")
        if self.path.exists() and not self.path.is_file():
            raise StoreError(f"{self.path} is not a regular file (a device, a pipe or a socket): move it away or "
                             f"choose another output folder")
        existed = self.path.exists() and self.path.stat().st_size > 0
        if readonly:
            self._conn = self._open_readonly(existed)
        else:
            if existed and not os.access(self.path, os.W_OK):
                raise StoreError(f"{self.path} is read-only: a run needs to write it (make it writable or choose "
                                 f"another output folder); --no-run reports on it as it is")
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._conn = sqlite3.connect(str(self.path), timeout=30.0)
        try:
            if existed:
                self._check()
            if not readonly:
                self._conn.execute("PRAGMA journal_mode=WAL")
                with self._conn:
                    self._conn.execute(_META)
                    self._conn.execute(_EPISODES)
                    self._conn.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)",
                                       (str(SCHEMA_VERSION),))
        except sqlite3.DatabaseError as err:
            self._conn.close()
            raise StoreError(f"{self.path} is not a usable results database ({err}); it was left as it is: "
                             f"move it away or choose another output folder") from err

    def _open_readonly(self, existed: bool) -> sqlite3.Connection:
        if not existed:
            conn = sqlite3.connect(":memory:")
            conn.execute(_META)
            conn.execute(_EPISODES)
            return conn
        uri = self.path.resolve().as_uri()
        # a WAL database read where its -shm file cannot be made: only as an immutable file
        writable = os.access(self.path.parent, os.W_OK)
        return sqlite3.connect(f"{uri}?mode=ro" if writable else f"{uri}?immutable=1", uri=True, timeout=30.0)

    def _check(self) -> None:
        """An existing file must be an intact database of this schema (or an empty database)."""
        ok = self._conn.execute("PRAGMA quick_check").fetchone()[0]
        if ok != "ok":
            raise sqlite3.DatabaseError(f"integrity check: {ok}")
        tables = {r[0] for r in self._conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        if tables and not {"meta", "episodes"} <= tables:
            raise sqlite3.DatabaseError(f"tables {sorted(tables)} are not a results store's")
        if "meta" in tables:
            row = self._conn.execute("SELECT value FROM meta WHERE name='schema_version'").fetchone()
            if row is not None and int(row[0]) == 1 and self.readonly:
                raise sqlite3.DatabaseError("schema version 1: run once without --no-run to upgrade it")
            if row is not None and int(row[0]) == 1:
                self._upgrade_from_1()
            elif row is not None and int(row[0]) != SCHEMA_VERSION:
                raise sqlite3.DatabaseError(f"schema version {row[0]}, this code reads {SCHEMA_VERSION}")

    def _upgrade_from_1(self) -> None:
        """Schema 1 keyed rows by the preset's name: its rows move to schema 2's table, keyed by
        their config hash, in one transaction; the old table stays as ``episodes_v1``."""
        with self._conn:
            self._conn.execute("BEGIN")  # DDL too: sqlite3 opens no transaction for it by itself
            self._conn.execute("ALTER TABLE episodes RENAME TO episodes_v1")
            self._conn.execute(_EPISODES)
            self._conn.execute(f"INSERT OR IGNORE INTO episodes ({', '.join(_COLUMNS)}) SELECT {', '.join(_COLUMNS)} "
                               f"FROM episodes_v1 ORDER BY written")
            self._conn.execute("UPDATE meta SET value = ? WHERE name = 'schema_version'", (str(SCHEMA_VERSION),))

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> ResultsStore:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def put(self, key: EpisodeKey, metrics: dict, curve: list, code_version: str, preset: str) -> bool:
        """Store one episode in one transaction; False (and nothing written) if the key is stored.
        A write the file refuses (a full disk, a folder turned read-only) is a StoreError; the
        rows stored before it are kept."""
        try:
            with self._conn:
                cur = self._conn.execute(
                    f"INSERT OR IGNORE INTO episodes ({', '.join(_COLUMNS)}) VALUES ({', '.join('?' * len(_COLUMNS))})",
                    (*key.astuple(), preset, json.dumps(metrics, sort_keys=True), json.dumps(list(curve)),
                     code_version, time.time()))
        except sqlite3.Error as err:
            raise StoreError(f"cannot write to {self.path} ({err}); the episodes stored before are kept: free the "
                             f"space or fix the folder's permissions and run again to go on") from err
        return cur.rowcount == 1

    def has(self, key: EpisodeKey) -> bool:
        q = "SELECT 1 FROM episodes WHERE " + " AND ".join(f"{f} = ?" for f in KEY_FIELDS)
        return self._conn.execute(q, key.astuple()).fetchone() is not None

    def keys(self) -> set[EpisodeKey]:
        """The stored episodes' keys."""
        return {EpisodeKey.from_tuple(r) for r in self._conn.execute(f"SELECT {', '.join(KEY_FIELDS)} FROM episodes")}

    def rows(self, config_hashes=None) -> list[EpisodeRow]:
        """Every stored episode (of these config hashes, if given), in key order."""
        q = f"SELECT {', '.join(_COLUMNS)} FROM episodes"
        args: tuple = ()
        if config_hashes is not None:
            args = tuple(sorted(set(config_hashes)))
            q += f" WHERE config_hash IN ({', '.join('?' * len(args))})"
        out = []
        for r in self._conn.execute(q + " ORDER BY " + ", ".join(KEY_FIELDS), args):
            key = EpisodeKey.from_tuple(r[:6])
            try:
                metrics, curve = json.loads(r[7]), json.loads(r[8])
                if not isinstance(metrics, dict) or not isinstance(curve, list):
                    raise ValueError("metrics must be a JSON object and curve a JSON list")
                _check_row(metrics, curve)
            except ValueError as err:
                where = " AND ".join(f"{f} = {v!r}" for f, v in zip(KEY_FIELDS, key.astuple(), strict=True))
                raise StoreError(f"{self.path}: the stored row of {key.method} {key.scene} {key.object} {key.motion} "
                                 f"run {key.run} ({key.config_hash}) is corrupt ({err}); the file was left as it is: "
                                 f"delete that row (DELETE FROM episodes WHERE {where}) and the next run computes it "
                                 f"again") from err
            out.append(EpisodeRow(key=key, preset=r[6], metrics=metrics, curve=curve, code_version=r[9],
                                  written=r[10]))
        return out


# the figures tables read from a row's metrics: the first is in every row, the others numbers where present
TABLED_METRICS = ("coverage", "completeness_cm", "auc", "detected", "measured")


def _check_row(metrics: dict, curve: list) -> None:
    """A row's metrics hold a coverage and a number for each tabled figure they hold, and its
    curve at least one step of numbers (a ValueError saying which is not)."""
    for k in TABLED_METRICS:
        v = metrics.get(k)
        if (k == TABLED_METRICS[0] or k in metrics) and (isinstance(v, bool) or not isinstance(v, (int, float))):
            raise ValueError(f"metrics[{k!r}] is {v!r}, not a number")
    if not curve or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                            for step in curve for v in (step if isinstance(step, list) else [step])):
        raise ValueError("the coverage curve is empty or holds something that is not a number")


class OutputLock:
    """An exclusive lock on an output folder while a run writes into it, so that a second run
    into the same folder is refused at once instead of computing every episode twice. The lock
    is the kernel's (``flock`` on ``.lock`` in the folder): it ends with the process, however that
    ends, and the file left behind means nothing by itself."""

    def __init__(self, folder: str | pathlib.Path):
        self.folder = pathlib.Path(folder)
        self._fd: int | None = None

    def __enter__(self) -> OutputLock:
        self.folder.mkdir(parents=True, exist_ok=True)
        path = self.folder / ".lock"
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 200, 0).decode(errors="replace").strip() or "another process"
            os.close(fd)
            raise StoreError(f"another run is writing into {self.folder} ({holder}): wait for it to finish, or "
                             f"choose another --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"pid {os.getpid()}, since {time.strftime('%Y-%m-%d %H:%M:%S')}".encode(), 0)
        self._fd = fd
        return self

    def __exit__(self, *exc) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing releases the lock
            self._fd = None
