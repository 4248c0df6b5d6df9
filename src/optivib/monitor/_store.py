"""The monitoring store: one SQLite file (WAL mode: readers never block the writer), schema versioned.

Tables (schema version :data:`SCHEMA_VERSION`; ``docs/how-to/monitoring.md`` documents them):

``meta``
    ``key, value``: ``schema_version``, ``created_utc``, ``optivib_version``.
``runs``
    One row per run: ``run_id, source`` (passwords and query strings removed), ``kind``
    (``file``, ``folder``, ``stream``, ``device``), ``config`` (the effective configuration, JSON),
    ``version``, ``started_utc, stopped_utc, status`` (``running``, ``stopped``, ``failed``),
    ``stop_reason, frames, dropped_frames, segments`` and the processing latency percentiles
    ``latency_p50_s, latency_p95_s, latency_p99_s, latency_max_s`` (arrival to commit, of the frames
    after the reference frames, which wait for the reference to be built).
``reference``
    The frames the trackers built their reference from (``run_id, i, frame, t_s, image`` as ``.npy``
    bytes): a resumed run starts its trackers on them, so displacements stay relative to the same
    zero.
``samples``
    One row per run, target and frame, key ``(run_id, target, frame)``: ``t_s`` (source time),
    ``t_utc`` (arrival, s since 1970), ``latency_s`` (arrival to commit) and the columns of
    ``targets.csv`` (:data:`SAMPLE_COLUMNS`; world-frame columns carry the prefix ``world_``,
    because SQLite's column names ignore case and ``dX_mm`` would be ``dx_mm``).
``peaks``
    Rolling spectrum peaks: ``run_id, target, column, t_start_s, t_end_s, t_utc, rank, f_hz,
    amplitude, unit``.
``alarms``
    ``run_id, t_s, t_utc, target, rule, kind, state`` (``raised``/``cleared``), ``value, threshold,
    message``.
``poses``
    The online fusion of pose sources (``fusion`` in ``monitor.yaml``): ``run_id, t_s, x_m, y_m,
    z_m, qx, qy, qz, qw, state`` (``FUSED``, ``A+B``, ``<NAME>_ONLY``, ``HALT``), ``sigma_x_m ...
    sigma_rz_rad, sources``; key ``(run_id, t_s)``.
``events``
    ``run_id, t_utc, kind, frame, detail``: connects, disconnects, gaps, dropped frames, resumes,
    stops.

Every write is a transaction: a batch of samples with its alarms and events is committed whole or
not at all, so a crash (``kill -9``) loses only the uncommitted batch, which a resumed run
processes again; the primary key makes a duplicate impossible.
"""

from __future__ import annotations

import io
import json
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .._errors import OptivibError

__all__ = ["Store", "RunInfo", "SCHEMA_VERSION", "SAMPLE_COLUMNS", "store_column"]

SCHEMA_VERSION = 1

#: the ``targets.csv`` columns a sample can have (beyond ``frame, t_s, target``), with their SQL types
SAMPLE_COLUMNS: tuple[tuple[str, str], ...] = (
    ("x_px", "REAL"), ("y_px", "REAL"), ("dx_px", "REAL"), ("dy_px", "REAL"), ("sigma_px", "REAL"),
    ("valid", "INTEGER"), ("reason", "TEXT"), ("dx_mm", "REAL"), ("dy_mm", "REAL"), ("sigma_mm", "REAL"),
    ("sigma_x_px", "REAL"), ("sigma_y_px", "REAL"),
    ("a_px", "REAL"), ("b_px", "REAL"), ("phi_rad", "REAL"), ("sigma_a_px", "REAL"), ("sigma_b_px", "REAL"),
    *((f"d{a}_cam_mm", "REAL") for a in "xyz"), *((f"sigma_d{a}_cam_mm", "REAL") for a in "xyz"),
    *((f"world_{a}_mm", "REAL") for a in "XYZ"), *((f"world_sigma_{a}_mm", "REAL") for a in "XYZ"),
    *((f"world_d{a}_mm", "REAL") for a in "XYZ"), *((f"world_sigma_d{a}_mm", "REAL") for a in "XYZ"),
)
_SAMPLE_NAMES = frozenset(n for n, _ in SAMPLE_COLUMNS)


def store_column(csv_column: str) -> str:
    """The store's name of a ``targets.csv`` column (world-frame columns get the prefix ``world_``)."""
    if any(c in csv_column for c in "XYZ") and not csv_column.endswith("_cam_mm"):
        return "world_" + csv_column
    return csv_column


_SCHEMA = f"""
CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE runs (
    run_id INTEGER PRIMARY KEY, source TEXT NOT NULL, kind TEXT NOT NULL, config TEXT NOT NULL,
    version TEXT NOT NULL, started_utc REAL NOT NULL, stopped_utc REAL, status TEXT NOT NULL,
    stop_reason TEXT, frames INTEGER NOT NULL DEFAULT 0, dropped_frames INTEGER NOT NULL DEFAULT 0,
    segments INTEGER NOT NULL DEFAULT 1, latency_p50_s REAL, latency_p95_s REAL, latency_p99_s REAL,
    latency_max_s REAL);
CREATE TABLE reference (
    run_id INTEGER NOT NULL REFERENCES runs(run_id), i INTEGER NOT NULL, frame INTEGER NOT NULL,
    t_s REAL NOT NULL, image BLOB NOT NULL, PRIMARY KEY (run_id, i));
CREATE TABLE samples (
    run_id INTEGER NOT NULL REFERENCES runs(run_id), target TEXT NOT NULL, frame INTEGER NOT NULL,
    t_s REAL NOT NULL, t_utc REAL NOT NULL, latency_s REAL,
    {", ".join(f"{n} {t}" for n, t in SAMPLE_COLUMNS)},
    PRIMARY KEY (run_id, target, frame)) WITHOUT ROWID;
CREATE INDEX samples_time ON samples (run_id, target, t_s);
CREATE TABLE peaks (
    run_id INTEGER NOT NULL REFERENCES runs(run_id), target TEXT NOT NULL, "column" TEXT NOT NULL,
    t_start_s REAL NOT NULL, t_end_s REAL NOT NULL, t_utc REAL NOT NULL, rank INTEGER NOT NULL,
    f_hz REAL NOT NULL, amplitude REAL, unit TEXT,
    PRIMARY KEY (run_id, target, "column", t_end_s, rank));
CREATE TABLE alarms (
    id INTEGER PRIMARY KEY, run_id INTEGER NOT NULL REFERENCES runs(run_id), t_s REAL, t_utc REAL NOT NULL,
    target TEXT NOT NULL, rule TEXT NOT NULL, kind TEXT NOT NULL, state TEXT NOT NULL, value REAL,
    threshold REAL, message TEXT);
CREATE TABLE poses (
    run_id INTEGER NOT NULL REFERENCES runs(run_id), t_s REAL NOT NULL, x_m REAL, y_m REAL, z_m REAL,
    qx REAL, qy REAL, qz REAL, qw REAL, state TEXT NOT NULL, sigma_x_m REAL, sigma_y_m REAL, sigma_z_m REAL,
    sigma_rx_rad REAL, sigma_ry_rad REAL, sigma_rz_rad REAL, sources TEXT, PRIMARY KEY (run_id, t_s)) WITHOUT ROWID;
CREATE TABLE events (
    id INTEGER PRIMARY KEY, run_id INTEGER NOT NULL REFERENCES runs(run_id), t_utc REAL NOT NULL,
    kind TEXT NOT NULL, frame INTEGER, detail TEXT);
"""


@dataclass(frozen=True)
class RunInfo:
    """A row of ``runs``."""

    run_id: int
    source: str
    kind: str
    config: dict
    status: str
    frames: int
    dropped_frames: int
    segments: int
    started_utc: float
    stopped_utc: float | None
    stop_reason: str | None


class Store:
    """The SQLite store of :mod:`optivib.monitor` (see the module docstring for the schema).

    Parameters
    ----------
    path : path
        The database file; created (with its folder) unless ``readonly``.
    readonly : bool
        Open for reading only (a dashboard, a report): never writes, never creates.

    Raises
    ------
    OptivibError
        The file is not an optivib store, was written by a newer schema, cannot be created or
        written (read-only, locked by another writer for longer than ``timeout_s``).
    """

    def __init__(self, path, *, readonly: bool = False, timeout_s: float = 10.0):
        self.path = Path(path)
        self.readonly = readonly
        if readonly:
            if not self.path.is_file():
                raise OptivibError(f"{self.path}: no such store")
            uri = f"file:{self.path.resolve().as_posix()}?mode=ro"
            try:
                self.db = sqlite3.connect(uri, uri=True, timeout=timeout_s, check_same_thread=False)
            except sqlite3.Error as exc:
                raise OptivibError(f"{self.path}: cannot open the store ({exc})") from None
        else:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self.db = sqlite3.connect(self.path, timeout=timeout_s, isolation_level=None,
                                          check_same_thread=False)
            except (OSError, sqlite3.Error) as exc:
                raise OptivibError(f"{self.path}: cannot open the store for writing "
                                   f"({getattr(exc, 'strerror', None) or exc})") from None
        try:
            self._check_or_create()
        except sqlite3.DatabaseError as exc:
            self.db.close()
            what = str(exc)
            if "locked" in what or "busy" in what:
                raise OptivibError(f"{self.path}: the store is locked by another process (another optivib "
                                   f"monitor writing to it?)") from None
            if "readonly" in what or "read-only" in what:
                raise OptivibError(f"{self.path}: the store is read-only (file or folder permissions)") from None
            raise OptivibError(f"{self.path}: not an optivib store ({what})") from None

    # -- schema ---------------------------------------------------------------------------------
    def _check_or_create(self) -> None:
        db = self.db
        tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if not tables:
            if self.readonly:
                raise OptivibError(f"{self.path}: an empty database, not an optivib store")
            from .. import __version__

            db.execute("PRAGMA journal_mode = WAL")
            db.execute("BEGIN IMMEDIATE")
            for stmt in _SCHEMA.split(";"):
                if stmt.strip():
                    db.execute(stmt)
            db.executemany("INSERT INTO meta (key, value) VALUES (?, ?)",
                           [("schema_version", str(SCHEMA_VERSION)), ("created_utc", repr(time.time())),
                            ("optivib_version", __version__)])
            db.execute("COMMIT")
            return
        if "meta" not in tables:
            raise OptivibError(f"{self.path}: not an optivib store (no meta table)")
        row = db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        version = int(row[0]) if row and str(row[0]).isdigit() else None
        if version is None:
            raise OptivibError(f"{self.path}: not an optivib store (no schema_version)")
        if version > SCHEMA_VERSION:
            raise OptivibError(f"{self.path}: written with store schema {version}, newer than this optivib's "
                               f"({SCHEMA_VERSION}); update optivib to read it")
        # (a migration from an older schema goes here when SCHEMA_VERSION grows)
        if not self.readonly:
            db.execute("PRAGMA journal_mode = WAL")
            # take the write lock once, now: a second writer fails here, before it starts
            db.execute("BEGIN IMMEDIATE")
            db.execute("COMMIT")

    def close(self) -> None:
        self.db.close()

    # -- runs -----------------------------------------------------------------------------------
    def begin_run(self, source: str, kind: str, config: dict) -> int:
        """A new run; returns its ``run_id``."""
        from .. import __version__

        with self._tx() as db:
            cur = db.execute("INSERT INTO runs (source, kind, config, version, started_utc, status) "
                             "VALUES (?, ?, ?, ?, ?, 'running')",
                             (source, kind, json.dumps(config, sort_keys=True), __version__, time.time()))
            run_id = int(cur.lastrowid)
            self._event(db, run_id, "start", None, f"{kind} {source}")
        return run_id

    def runs(self) -> list[RunInfo]:
        rows = self.db.execute("SELECT run_id, source, kind, config, status, frames, dropped_frames, segments, "
                               "started_utc, stopped_utc, stop_reason FROM runs ORDER BY run_id").fetchall()
        return [RunInfo(r[0], r[1], r[2], json.loads(r[3]), *r[4:]) for r in rows]

    def run(self, run_id: int) -> RunInfo:
        for r in self.runs():
            if r.run_id == run_id:
                return r
        raise OptivibError(f"{self.path}: no run {run_id}")

    def reopen_run(self, run_id: int, detail: str) -> None:
        """Mark a run ``running`` again (``--resume``), with a ``resume`` event."""
        with self._tx() as db:
            db.execute("UPDATE runs SET status = 'running', stopped_utc = NULL, stop_reason = NULL, "
                       "segments = segments + 1 WHERE run_id = ?", (run_id,))
            self._event(db, run_id, "resume", self.last_frame(run_id), detail)

    def close_run(self, run_id: int, status: str, reason: str, *, dropped_frames: int = 0) -> None:
        """End a run: its status and why, the frame count and the latency percentiles of its samples after
        the reference frames (those wait for the reference to be built)."""
        ref = self.db.execute("SELECT MAX(frame) FROM reference WHERE run_id = ?", (run_id,)).fetchone()[0]
        lat = np.array([r[0] for r in self.db.execute(
            "SELECT latency_s FROM samples WHERE run_id = ? AND latency_s IS NOT NULL AND frame > ?",
            (run_id, -1 if ref is None else int(ref)))], float)
        q = np.percentile(lat, [50, 95, 99, 100]).tolist() if lat.size else [None] * 4
        n = self.db.execute("SELECT COUNT(DISTINCT frame) FROM samples WHERE run_id = ?", (run_id,)).fetchone()[0]
        with self._tx() as db:
            db.execute("UPDATE runs SET status = ?, stop_reason = ?, stopped_utc = ?, frames = ?, "
                       "dropped_frames = dropped_frames + ?, latency_p50_s = ?, latency_p95_s = ?, "
                       "latency_p99_s = ?, latency_max_s = ? WHERE run_id = ?",
                       (status, reason, time.time(), int(n), int(dropped_frames), *q, run_id))
            self._event(db, run_id, "stop", self.last_frame(run_id), f"{status}: {reason}")

    def last_frame(self, run_id: int) -> int | None:
        """The last frame with a committed sample (None: none yet)."""
        row = self.db.execute("SELECT MAX(frame) FROM samples WHERE run_id = ?", (run_id,)).fetchone()
        return None if row[0] is None else int(row[0])

    # -- the reference --------------------------------------------------------------------------
    def save_reference(self, run_id: int, frames: Sequence) -> None:
        """Keep the frames the trackers started on (:class:`optivib.io.Frame`)."""
        rows = []
        for i, fr in enumerate(frames):
            buf = io.BytesIO()
            np.save(buf, np.asarray(fr.image), allow_pickle=False)
            rows.append((run_id, i, int(fr.index), float(fr.t_s), buf.getvalue()))
        with self._tx() as db:
            db.execute("DELETE FROM reference WHERE run_id = ?", (run_id,))
            db.executemany("INSERT INTO reference (run_id, i, frame, t_s, image) VALUES (?, ?, ?, ?, ?)", rows)

    def load_reference(self, run_id: int) -> list:
        from ..io import Frame

        rows = self.db.execute("SELECT frame, t_s, image FROM reference WHERE run_id = ? ORDER BY i",
                               (run_id,)).fetchall()
        return [Frame(index=int(f), t_s=float(t), image=np.load(io.BytesIO(b), allow_pickle=False))
                for f, t, b in rows]

    # -- batches --------------------------------------------------------------------------------
    def write_batch(self, run_id: int, samples: dict | None = None, *, alarms: Iterable = (),
                    events: Iterable = (), peaks: Iterable = (), poses: Iterable = ()) -> int:
        """Commit one batch in one transaction; returns the number of sample rows.

        ``samples``: columns (equal-length sequences) ``target, frame, t_s, t_utc, latency_s`` and any of
        :data:`SAMPLE_COLUMNS` (``targets.csv`` names are mapped by :func:`store_column`);
        ``alarms``: :class:`~optivib.monitor._alarms.AlarmChange`; ``events``: ``(kind, frame, detail)``;
        ``peaks``: ``(target, column, t_start_s, t_end_s, rank, f_hz, amplitude, unit)``; ``poses``: ``(t_s, x_m,
        y_m, z_m, qx, qy, qz, qw, state, 6 sigmas, sources)``.
        """
        now = time.time()
        n = 0
        with self._tx() as db:
            if samples:
                cols = {store_column(k): v for k, v in samples.items()}
                unknown = [k for k in cols if k not in _SAMPLE_NAMES and k not in
                           ("target", "frame", "t_s", "t_utc", "latency_s")]
                if unknown:
                    raise OptivibError(f"{self.path}: no store column for {unknown[0]!r}")
                names = list(cols)
                n = len(cols["frame"])
                rows = zip(*(_sql_values(cols[k]) for k in names))
                db.executemany(f"INSERT INTO samples (run_id, {', '.join(names)}) VALUES "
                               f"(?, {', '.join('?' * len(names))})", ((run_id, *r) for r in rows))
            for a in alarms:
                db.execute("INSERT INTO alarms (run_id, t_s, t_utc, target, rule, kind, state, value, threshold, "
                           "message) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                           (run_id, _f(a.t_s), a.t_utc, a.target, a.rule, a.kind, a.state, _f(a.value),
                            _f(a.threshold), a.message))
            for kind, frame, detail in events:
                self._event(db, run_id, kind, frame, detail, now)
            db.executemany('INSERT OR IGNORE INTO peaks (run_id, target, "column", t_start_s, t_end_s, t_utc, '
                           'rank, f_hz, amplitude, unit) VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?)',
                           [(run_id, t, c, _f(a), _f(b), now, int(k), _f(f), _f(amp), u)
                            for t, c, a, b, k, f, amp, u in peaks])
            db.executemany("INSERT INTO poses VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)",
                           [(run_id, float(r[0]), *(_f(v) for v in r[1:8]), r[8], *(_f(v) for v in r[9:15]), r[15])
                            for r in poses])
        return n

    def add_event(self, run_id: int, kind: str, detail: str, frame: int | None = None) -> None:
        with self._tx() as db:
            self._event(db, run_id, kind, frame, detail)

    def add_dropped(self, run_id: int, n: int) -> None:
        with self._tx() as db:
            db.execute("UPDATE runs SET dropped_frames = dropped_frames + ? WHERE run_id = ?", (int(n), run_id))

    # -- reading --------------------------------------------------------------------------------
    def query(self, sql: str, params: Sequence = ()) -> list[tuple]:
        """Rows of a parameterised read query."""
        return self.db.execute(sql, tuple(params)).fetchall()

    # -- helpers --------------------------------------------------------------------------------
    def _event(self, db, run_id, kind, frame, detail, t_utc=None) -> None:
        db.execute("INSERT INTO events (run_id, t_utc, kind, frame, detail) VALUES (?, ?, ?, ?, ?)",
                   (run_id, time.time() if t_utc is None else t_utc, kind, frame, detail))

    def _tx(self):
        return _Transaction(self)


class _Transaction:
    """``BEGIN IMMEDIATE`` ... ``COMMIT`` (``ROLLBACK`` on an exception), with errors made one line."""

    def __init__(self, store: Store):
        self.store = store

    def __enter__(self):
        if self.store.readonly:
            raise OptivibError(f"{self.store.path}: opened read-only")
        try:
            self.store.db.execute("BEGIN IMMEDIATE")
        except sqlite3.OperationalError as exc:
            raise OptivibError(f"{self.store.path}: cannot write to the store ({exc})") from None
        return self.store.db

    def __exit__(self, exc_type, exc, tb):
        db = self.store.db
        if exc_type is None:
            try:
                db.execute("COMMIT")
            except sqlite3.OperationalError as e:
                db.execute("ROLLBACK")
                raise OptivibError(f"{self.store.path}: cannot write to the store ({e})") from None
            return False
        db.execute("ROLLBACK")
        if isinstance(exc, sqlite3.IntegrityError):
            raise OptivibError(f"{self.store.path}: {exc} (a sample stored twice?)") from None
        if isinstance(exc, sqlite3.OperationalError):
            raise OptivibError(f"{self.store.path}: cannot write to the store ({exc})") from None
        return False


def _f(v):
    """A float for SQL, or None for NaN/missing."""
    if v is None:
        return None
    v = float(v)
    return v if np.isfinite(v) else None


def _sql_values(col):
    a = np.asarray(col)
    if a.dtype.kind == "f":
        return [None if not np.isfinite(v) else float(v) for v in a.tolist()]
    if a.dtype.kind in "iub":
        return [int(v) for v in a.tolist()]
    return [None if v is None else str(v) for v in a.tolist()]
