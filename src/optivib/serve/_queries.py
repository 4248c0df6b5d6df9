"""The dashboard's reads of a monitoring store: parameterised, read-only, one short transaction per request.

Each method answers one API route with a JSON-ready ``dict``.  A request reads inside one read transaction
(``BEGIN`` ... ``COMMIT``: a consistent snapshot), which in WAL mode never blocks the writer; a lock lets the
server's threads share the store's one connection.
"""

from __future__ import annotations

import threading
from contextlib import contextmanager

from ..monitor import Store

__all__ = ["ApiError", "StoreReader", "SAMPLE_FIELDS"]

#: the columns of ``/api/samples`` rows
SAMPLE_FIELDS = ("frame", "t_s", "t_utc", "dx_px", "dy_px", "sigma_px", "dx_mm", "dy_mm", "sigma_mm", "valid",
                 "reason")
_VALUE_FIELDS = ("frame", "t_s", "t_utc", "dx_px", "dy_px", "sigma_px", "dx_mm", "dy_mm", "sigma_mm")
_RUN_FIELDS = ("run_id", "source", "kind", "version", "started_utc", "stopped_utc", "status", "stop_reason",
               "frames", "dropped_frames", "segments", "latency_p50_s", "latency_p95_s", "latency_p99_s",
               "latency_max_s")
_ALARM_FIELDS = ("id", "t_s", "t_utc", "target", "rule", "kind", "state", "value", "threshold", "message")
_EVENT_FIELDS = ("id", "t_utc", "kind", "frame", "detail")


class ApiError(Exception):
    """A request the API refuses: its HTTP status and a one-line message naming the parameter."""

    def __init__(self, status: int, message: str):
        super().__init__(message)
        self.status = status
        self.message = message


class StoreReader:
    """The API's queries over an open, read-only :class:`optivib.monitor.Store`.

    Parameters
    ----------
    store : Store
        Opened with ``readonly=True``; shared by the server's threads (one query at a time).

    Notes
    -----
    ``run=None`` means the latest run.  An unknown run raises :class:`ApiError` 404; an unknown target is
    not an error (a live run may not have stored it yet): it has no rows.
    """

    def __init__(self, store: Store):
        self.store = store
        self._lock = threading.Lock()

    @contextmanager
    def _snapshot(self):
        with self._lock:
            self.store.db.execute("BEGIN")
            try:
                yield self.store.query
            finally:
                self.store.db.execute("COMMIT")  # ends the read transaction; nothing was written

    @staticmethod
    def _run_id(q, run: int | None) -> int:
        if run is None:
            latest = q("SELECT MAX(run_id) FROM runs")[0][0]
            if latest is None:
                raise ApiError(404, "run: the store has no runs yet")
            return int(latest)
        if not q("SELECT 1 FROM runs WHERE run_id = ?", (run,)):
            raise ApiError(404, f"run {run}: no such run in the store")
        return run

    def runs(self) -> dict:
        """``{"store", "latest", "runs": [{run_id, source, kind, status, frames, ...}]}``."""
        with self._snapshot() as q:
            rows = q(f"SELECT {', '.join(_RUN_FIELDS)} FROM runs ORDER BY run_id")
        runs = [dict(zip(_RUN_FIELDS, r)) for r in rows]
        return {"store": self.store.path.name, "latest": runs[-1]["run_id"] if runs else None, "runs": runs}

    def targets(self, run: int | None) -> dict:
        """Per target: sample counts, first and last ``t_s``, the last sample's validity, the last valid values."""
        with self._snapshot() as q:
            run_id = self._run_id(q, run)
            rows = q("SELECT target, COUNT(*), SUM(valid), MIN(t_s), MAX(t_s), MAX(t_utc) FROM samples "
                     "WHERE run_id = ? GROUP BY target ORDER BY target", (run_id,))
            targets = []
            for name, n, n_valid, first, last, last_utc in rows:
                frame, valid, reason = q("SELECT frame, valid, reason FROM samples WHERE run_id = ? AND target = ? "
                                         "ORDER BY t_s DESC, frame DESC LIMIT 1", (run_id, name))[0]
                good = q(f"SELECT {', '.join(_VALUE_FIELDS)} FROM samples WHERE run_id = ? AND target = ? "
                         "AND valid = 1 ORDER BY t_s DESC, frame DESC LIMIT 1", (run_id, name))
                last_valid = dict(zip(_VALUE_FIELDS, good[0])) if good else None
                unit = None if last_valid is None else ("px" if last_valid["dx_mm"] is None else "mm")
                targets.append({"target": name, "n": n, "n_valid": n_valid or 0, "first_t_s": first,
                                "last_t_s": last, "last_t_utc": last_utc, "unit": unit,
                                "last": {"frame": frame, "valid": valid, "reason": reason},
                                "last_valid": last_valid})
        return {"run_id": run_id, "targets": targets}

    def samples(self, run: int | None, target: str, since: float | None, limit: int) -> dict:
        """The first ``limit`` samples of ``target`` with ``t_s > since``, in time order.

        ``more`` says the limit cut the answer: ask again with ``since=next_since``.
        """
        where = "run_id = ? AND target = ?" + ("" if since is None else " AND t_s > ?")
        with self._snapshot() as q:
            run_id = self._run_id(q, run)
            params = (run_id, target) + (() if since is None else (since,))
            rows = q(f"SELECT {', '.join(SAMPLE_FIELDS)} FROM samples WHERE {where} ORDER BY t_s, frame LIMIT ?",
                     (*params, limit))
        return {"run_id": run_id, "target": target, "since": since, "columns": list(SAMPLE_FIELDS),
                "rows": [list(r) for r in rows], "more": len(rows) == limit,
                "next_since": rows[-1][1] if rows else since}

    def peaks(self, run: int | None, target: str) -> dict:
        """Per spectrum column of ``target``: the latest window's peaks and the trend of the rank-0 peak."""
        with self._snapshot() as q:
            run_id = self._run_id(q, run)
            rows = q('SELECT "column", t_start_s, t_end_s, t_utc, rank, f_hz, amplitude, unit FROM peaks '
                     'WHERE run_id = ? AND target = ? ORDER BY "column", t_end_s, rank', (run_id, target))
        series: dict[str, dict] = {}
        for column, t0, t1, t_utc, rank, f_hz, amplitude, unit in rows:
            s = series.setdefault(column, {"unit": unit, "latest": None,
                                           "trend": {"t_end_s": [], "t_utc": [], "f_hz": [], "amplitude": []}})
            if rank == 0:
                for key, v in (("t_end_s", t1), ("t_utc", t_utc), ("f_hz", f_hz), ("amplitude", amplitude)):
                    s["trend"][key].append(v)
            if s["latest"] is None or t1 > s["latest"]["t_end_s"]:
                s["latest"] = {"t_start_s": t0, "t_end_s": t1, "t_utc": t_utc, "peaks": []}
            s["latest"]["peaks"].append({"rank": rank, "f_hz": f_hz, "amplitude": amplitude})
        return {"run_id": run_id, "target": target, "series": series}

    def alarms(self, run: int | None, after: int, limit: int) -> dict:
        """The newest ``limit`` alarm changes with ``id > after`` (in id order) and each rule's current state."""
        with self._snapshot() as q:
            run_id = self._run_id(q, run)
            rows = q(f"SELECT {', '.join(_ALARM_FIELDS)} FROM alarms WHERE run_id = ? AND id > ? "
                     "ORDER BY id DESC LIMIT ?", (run_id, after, limit))
            current = q(f"SELECT {', '.join('a.' + f for f in _ALARM_FIELDS)} FROM alarms AS a JOIN "
                        "(SELECT MAX(id) AS id FROM alarms WHERE run_id = ? GROUP BY target, rule) AS m "
                        "ON a.id = m.id ORDER BY a.target, a.rule", (run_id,))
        return {"run_id": run_id, "alarms": [dict(zip(_ALARM_FIELDS, r)) for r in reversed(rows)],
                "current": [dict(zip(_ALARM_FIELDS, r)) for r in current]}

    def events(self, run: int | None, after: int, limit: int) -> dict:
        """The newest ``limit`` events with ``id > after``, in id order."""
        with self._snapshot() as q:
            run_id = self._run_id(q, run)
            rows = q(f"SELECT {', '.join(_EVENT_FIELDS)} FROM events WHERE run_id = ? AND id > ? "
                     "ORDER BY id DESC LIMIT ?", (run_id, after, limit))
        return {"run_id": run_id, "events": [dict(zip(_EVENT_FIELDS, r)) for r in reversed(rows)]}
