"""The results store: one SQLite file, one row per episode, written atomically.

A row is keyed by (method, scene, object, motion, run, preset) and holds the episode's
metrics, its per-step coverage curve, the hash of the resolved configuration and the code
version. Writing an episode is one transaction, so a crash or a kill leaves either the whole
row or none of it; writing a key that is already stored changes nothing (a re-run skips
what is there and counts nothing twice). The file is in WAL mode, so readers never block the
writer. A file that is not a results database is reported and never written to.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import sqlite3
import time

SCHEMA_VERSION = 1
KEY_FIELDS = ("method", "scene", "object", "motion", "run", "preset")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (name TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS episodes (
    method TEXT NOT NULL, scene TEXT NOT NULL, object TEXT NOT NULL, motion TEXT NOT NULL,
    run INTEGER NOT NULL, preset TEXT NOT NULL,
    metrics TEXT NOT NULL,      -- JSON object of the episode's figures
    curve TEXT NOT NULL,        -- JSON list: coverage (percent) after each step
    config_hash TEXT NOT NULL,
    code_version TEXT NOT NULL,
    written REAL NOT NULL,      -- Unix time
    PRIMARY KEY (method, scene, object, motion, run, preset)
);
"""


class StoreError(RuntimeError):
    """The results file cannot be used as it is; it has been left untouched."""


@dataclasses.dataclass(frozen=True)
class EpisodeKey:
    """What names one episode of the protocol."""

    method: str
    scene: str
    object: str
    motion: str
    run: int
    preset: str

    def astuple(self) -> tuple:
        return tuple(getattr(self, f) for f in KEY_FIELDS)


@dataclasses.dataclass(frozen=True)
class EpisodeRow:
    """One stored episode."""

    key: EpisodeKey
    metrics: dict
    curve: list
    config_hash: str
    code_version: str
    written: float


class ResultsStore:
    """Episodes in a SQLite file at ``path`` (created with its folder if missing)."""

    def __init__(self, path: str | pathlib.Path):
        self.path = pathlib.Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        existed = self.path.exists() and self.path.stat().st_size > 0
        self._conn = sqlite3.connect(str(self.path), timeout=30.0)
        try:
            if existed:
                self._check()
            self._conn.execute("PRAGMA journal_mode=WAL")
            with self._conn:
                self._conn.executescript(_SCHEMA)
                self._conn.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
        except sqlite3.DatabaseError as err:
            self._conn.close()
            raise StoreError(f"{self.path} is not a usable results database ({err}); it was left as it is: "
                             f"move it away or choose another output folder") from err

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
            if row is not None and int(row[0]) != SCHEMA_VERSION:
                raise sqlite3.DatabaseError(f"schema version {row[0]}, this code reads {SCHEMA_VERSION}")

    def close(self) -> None:
        self._conn.close()

    def __enter__(self) -> "ResultsStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def put(self, key: EpisodeKey, metrics: dict, curve: list, config_hash: str, code_version: str) -> bool:
        """Store one episode in one transaction; False (and nothing written) if the key is stored."""
        with self._conn:
            cur = self._conn.execute(
                "INSERT OR IGNORE INTO episodes VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (*key.astuple(), json.dumps(metrics, sort_keys=True), json.dumps(list(curve)), config_hash,
                 code_version, time.time()))
        return cur.rowcount == 1

    def has(self, key: EpisodeKey) -> bool:
        q = "SELECT 1 FROM episodes WHERE " + " AND ".join(f"{f} = ?" for f in KEY_FIELDS)
        return self._conn.execute(q, key.astuple()).fetchone() is not None

    def keys(self, preset: str | None = None) -> set[EpisodeKey]:
        """The stored episodes' keys (of one preset, if given)."""
        q, args = f"SELECT {', '.join(KEY_FIELDS)} FROM episodes", ()
        if preset is not None:
            q, args = q + " WHERE preset = ?", (preset,)
        return {EpisodeKey(*r) for r in self._conn.execute(q, args)}

    def rows(self, preset: str | None = None) -> list[EpisodeRow]:
        """Every stored episode (of one preset, if given), in key order."""
        q = f"SELECT {', '.join(KEY_FIELDS)}, metrics, curve, config_hash, code_version, written FROM episodes"
        args: tuple = ()
        if preset is not None:
            q, args = q + " WHERE preset = ?", (preset,)
        out = []
        for r in self._conn.execute(q + " ORDER BY " + ", ".join(KEY_FIELDS), args):
            out.append(EpisodeRow(EpisodeKey(*r[:6]), json.loads(r[6]), json.loads(r[7]), r[8], r[9], r[10]))
        return out
