"""Campaigns: many recordings, each tracked into the folder ``optivib track`` would write, and one
summary table (``summary.csv``, ``summary.parquet``).

A manifest (YAML) lists the recordings::

    defaults:                       # optional: options of every recording
      track: {target: {board: 3x3}, scale: {mm_per_px: 0.5}}
      spectrum: {peaks: 3, fmax_hz: 30}
    recordings:
      - video: boom-01.mp4          # paths relative to the manifest's folder
        name: boom-01               # optional: the output folder (default: the file's stem)
        track: {input: {fps_hz: 240}}   # over the defaults
      - glob: "bridge/*.mp4"        # every match a recording, with the same options

(a plain list of recordings is a manifest without defaults).  ``track`` holds the sections of a
``run.yaml`` (``optivib track --config``); ``spectrum`` the peak search of the summary (``column``,
``target``, ``window``, ``peaks``, ``fmin_hz``, ``fmax_hz``, ``min_prominence``).  Everything is
checked before anything starts (:func:`read_manifest`).

A recording is complete when its folder holds ``batch.json`` (written last, atomically) with the
SHA-256 of its input and of its settings: a rerun skips it if both are unchanged, and redoes it
otherwise, so a batch killed at any moment loses nothing and redoes only the recording it was in.
A rerun reads the bytes of a recording again only when its files' names, sizes or modification times
differ from those ``batch.json`` recorded (:func:`input_fingerprint`).
A recording that fails is recorded with its one-line error and does not stop the others.
"""

from __future__ import annotations

import glob as _glob
import hashlib
import json
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .._errors import OptivibError
from ..config import MeasureConfig

__all__ = ["BatchResult", "Recording", "SpectrumOptions", "read_manifest", "run_batch", "SUMMARY_COLUMNS"]

log = logging.getLogger(__name__)

_ENTRY_KEYS = ("video", "glob", "name", "track", "spectrum")
_N_PEAKS = 3  # peaks in the summary table
#: columns of summary.csv / summary.parquet
SUMMARY_COLUMNS = ("recording", "input", "status", "error", "frames", "valid_fraction", "target",
                   "rms_dx_px", "rms_dy_px", "rms_dx_mm", "rms_dy_mm", "peaks_column",
                   *(f"peak{k}_{q}" for k in range(1, _N_PEAKS + 1) for q in ("hz", "amplitude")),
                   "elapsed_s", "input_sha256", "settings_sha256")
# paths inside a recording's track sections, resolved against the manifest's folder
_PATH_KEYS = (("scale", "camera"), ("scale", "extrinsics"), ("station", "log"))


@dataclass(frozen=True)
class SpectrumOptions:
    """The peak search of a recording's summary row (:func:`optivib.signal.find_peaks`); ``column``
    None: ``dy_mm`` when the recording is scaled, else ``dy_px``."""

    column: str | None = None
    target: str | None = None
    window: str = "hann"
    peaks: int = _N_PEAKS
    fmin_hz: float | None = None
    fmax_hz: float | None = None
    min_prominence: float = 5.0

    @classmethod
    def from_dict(cls, d: dict, where: str) -> "SpectrumOptions":
        if not isinstance(d, dict):
            raise OptivibError(f"{where}: expected a mapping of spectrum options")
        names = cls.__dataclass_fields__
        bad = sorted(set(map(str, d)) - set(names))
        if bad:
            raise OptivibError(f"{where}: unknown spectrum option {bad[0]!r} (expected {', '.join(names)})")
        out = cls(**d)
        for k in ("fmin_hz", "fmax_hz"):
            v = getattr(out, k)
            if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise OptivibError(f"{where}: spectrum.{k}: expected a frequency >= 0 in Hz, got {v!r}")
        if not (isinstance(out.peaks, int) and out.peaks >= 1):
            raise OptivibError(f"{where}: spectrum.peaks: expected an integer >= 1, got {out.peaks!r}")
        if not (isinstance(out.min_prominence, (int, float)) and out.min_prominence > 0):
            raise OptivibError(f"{where}: spectrum.min_prominence: expected a ratio > 0, got {out.min_prominence!r}")
        for k in ("column", "target", "window"):
            v = getattr(out, k)
            if v is not None and not isinstance(v, str):
                raise OptivibError(f"{where}: spectrum.{k}: expected a string, got {v!r}")
        return out

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True)
class Recording:
    """One recording of a campaign: its input, output folder name and settings."""

    name: str
    source: str
    config: MeasureConfig
    spectrum: SpectrumOptions = field(default_factory=SpectrumOptions)

    @property
    def settings_sha256(self) -> str:
        text = json.dumps({"track": self.config.to_dict(), "spectrum": self.spectrum.to_dict()}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()


def read_manifest(path: str | os.PathLike) -> list[Recording]:
    """The recordings of a manifest (see the module docstring), all checked.

    Raises
    ------
    OptivibError
        One line listing every problem found: the file unreadable or not YAML, an unknown key, an
        entry without ``video`` or ``glob`` (or with both), a missing file, a pattern matching
        nothing, a wrong track or spectrum option, two recordings with one name.
    """
    from ..io._yamlfile import parse_yaml

    path = Path(path)
    try:
        doc = parse_yaml(path.read_text(encoding="utf-8"), str(path))
    except OSError as exc:
        raise OptivibError(f"{path}: cannot read the manifest ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise OptivibError(f"{path}: not a text file (expected a YAML manifest)") from None
    base = path.resolve().parent  # absolute: workers elsewhere find the recordings
    defaults: dict = {}
    if isinstance(doc, dict):
        bad = sorted(set(map(str, doc)) - {"defaults", "recordings"})
        if bad:
            raise OptivibError(f"{path}: unknown key {bad[0]!r} (expected defaults, recordings)")
        defaults = doc.get("defaults") or {}
        entries = doc.get("recordings")
        if not isinstance(defaults, dict) or set(map(str, defaults)) - {"track", "spectrum"}:
            raise OptivibError(f"{path}: defaults: expected a mapping with track and/or spectrum")
    else:
        entries = doc
    if not isinstance(entries, list) or not entries:
        raise OptivibError(f"{path}: expected a list of recordings (each with video: or glob:)")
    problems: list[str] = []
    out: list[Recording] = []
    for i, e in enumerate(entries, start=1):
        where = f"recording {i}"
        if not isinstance(e, dict):
            problems.append(f"{where}: expected a mapping with video: or glob:, got {type(e).__name__}")
            continue
        bad = sorted(set(map(str, e)) - set(_ENTRY_KEYS))
        if bad:
            problems.append(f"{where}: unknown key {bad[0]!r} (expected {', '.join(_ENTRY_KEYS)})")
            continue
        if ("video" in e) == ("glob" in e):
            problems.append(f"{where}: give exactly one of video: and glob:")
            continue
        n_problems = len(problems)
        try:
            cfg = _config(defaults.get("track"), e.get("track"), base, where)
        except OptivibError as exc:
            problems.append(str(exc))
        try:
            spec = SpectrumOptions.from_dict({**(defaults.get("spectrum") or {}), **(e.get("spectrum") or {})}, where)
        except OptivibError as exc:
            problems.append(str(exc))
        if "video" in e:
            sources = [_resolve(base, str(e["video"]))]
            if not os.path.exists(sources[0]):
                problems.append(f"{where}: {e['video']}: no such file or folder")
        else:
            sources = sorted(_glob.glob(_resolve(base, str(e["glob"]))))
            if not sources:
                problems.append(f"{where}: glob {e['glob']!r} matches no file")
            if "name" in e:
                problems.append(f"{where}: name: a glob names each recording after its file; drop name:")
        if len(problems) > n_problems:
            continue
        for src in sources:
            name = str(e.get("name") or Path(src).stem)
            if not name or "/" in name or name in (".", ".."):
                problems.append(f"{where}: name {name!r}: expected a folder name")
                continue
            out.append(Recording(name=name, source=src, config=cfg, spectrum=spec))
    seen: dict[str, str] = {}
    for r in out:
        if r.name in seen:
            problems.append(f"two recordings named {r.name!r} ({seen[r.name]}, {r.source}): give them names")
        seen.setdefault(r.name, r.source)
    if problems:
        head = f"{len(problems)} problems: " if len(problems) > 1 else ""
        raise OptivibError(f"{path}: {head}{'; '.join(problems)}")
    return out


def _resolve(base: Path, p: str) -> str:
    p = os.path.expanduser(p)
    return p if os.path.isabs(p) else str(base / p)


def _config(default: dict | None, own: dict | None, base: Path, where: str) -> MeasureConfig:
    cfg = MeasureConfig()
    for part in (default, own):
        if part is None:
            continue
        if not isinstance(part, dict):
            raise OptivibError(f"{where}: track: expected a mapping of sections (target, scale, input, ...)")
        part = {sec: dict(v) if isinstance(v, dict) else v for sec, v in part.items()}
        for sec, key in _PATH_KEYS:
            if isinstance(part.get(sec), dict) and isinstance(part[sec].get(key), str):
                part[sec][key] = _resolve(base, part[sec][key])
        cfg = cfg.updated(part, f"{where}: track")
    return cfg.validate()


def _input_files(source: str) -> list[str]:
    return [source] if os.path.isfile(source) else sorted(os.path.join(d, f) for d, _, fs in os.walk(source)
                                                          for f in fs)


def input_fingerprint(source: str) -> str:
    """SHA-256 of a recording's file names, sizes and modification times (ns): a rerun whose recording
    shows the fingerprint of its complete earlier run takes that run's :func:`input_sha256` instead of
    reading the bytes again (as make and rsync decide what changed)."""
    h = hashlib.sha256()
    for f in _input_files(source):
        st = os.stat(f)
        h.update(f"{os.path.relpath(f, source)}\0{st.st_size}\0{st.st_mtime_ns}\0".encode())
    return h.hexdigest()


def input_sha256(source: str) -> str:
    """SHA-256 of a recording's bytes (a folder: of its files' names and bytes, in order)."""
    h = hashlib.sha256()
    files = _input_files(source)
    for f in files:
        if len(files) > 1:
            h.update(os.path.relpath(f, source).encode() + b"\0")
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


@dataclass(frozen=True)
class BatchResult:
    """What :func:`run_batch` did: one summary row per recording (:data:`SUMMARY_COLUMNS`), the files."""

    rows: list
    files: dict
    n_done: int        # recordings tracked by this run
    n_skipped: int     # recordings already complete (same input and settings)
    n_failed: int


def _row(rec: Recording, **values) -> dict:
    row = {c: None for c in SUMMARY_COLUMNS}
    row.update(recording=rec.name, input=rec.source, settings_sha256=rec.settings_sha256)
    row.update(values)
    return row


def run_one(rec: Recording, outdir: str, input_hash: str, fingerprint: str | None = None, cluster=None) -> dict:
    """Track one recording into ``outdir`` and return its summary row; a failure is the row's
    ``status`` and ``error`` (never raised).  ``batch.json`` is removed first and written last, with
    the input's :func:`input_fingerprint` besides the row.  ``cluster``: split the recording into
    chunks on it (:func:`optivib.measure.measure_video`'s ``cluster``)."""
    from ..io import atomic_write
    from ..measure import measure_video

    out = Path(outdir)
    marker = out / "batch.json"
    if marker.exists():
        marker.unlink()
    t0 = time.perf_counter()
    try:
        res = measure_video(rec.source, out, rec.config, cluster=cluster)
        row = _row(rec, status="ok" if res.run_info["complete"] else "incomplete", input_sha256=input_hash,
                   **_summary(res, rec.spectrum))
        if not res.run_info["complete"]:
            row["error"] = res.tracks[0].truncation_message
    except OptivibError as exc:
        row = _row(rec, status="failed", error=str(exc), input_sha256=input_hash)
    except Exception as exc:  # a bug must not stop the campaign: recorded, and logged with its traceback
        log.exception("%s: internal error", rec.source)
        row = _row(rec, status="failed", error=f"internal error ({type(exc).__name__}: {exc})", input_sha256=input_hash)
    row["elapsed_s"] = time.perf_counter() - t0
    if out.is_dir():
        with atomic_write(marker) as f:
            json.dump({**row, "input_fingerprint": fingerprint}, f, indent=1, default=str)
    return row


def _summary(res, spec: SpectrumOptions) -> dict:
    """Frames, valid fraction, RMS displacement (about the mean) and the dominant peaks of the measured target."""
    from ..signal import amplitude_spectrum, find_peaks, load_series

    refs = set(res.run_info["references"])
    k = next((i for i, t in enumerate(res.tracks) if t.target not in refs), 0)
    if spec.target is not None:
        names = [t.target for t in res.tracks]
        if spec.target not in names:
            raise OptivibError(f"spectrum.target {spec.target!r}: not a target of the run ({', '.join(names)})")
        k = names.index(spec.target)
    tr, disp = res.tracks[k], res.displacement[k]
    ok = tr.target_valid
    out = {"frames": int(tr.n_frames), "valid_fraction": float(ok.mean()) if tr.n_frames else 0.0,
           "target": tr.target}
    if ok.sum() >= 2:
        out["rms_dx_px"], out["rms_dy_px"] = (float(v) for v in np.std(tr.target_dxy_px[ok], axis=0))
        if disp is not None:
            d = disp.target_dxy_mm[disp.target_valid]
            if len(d) >= 2:
                out["rms_dx_mm"], out["rms_dy_mm"] = (float(v) for v in np.std(d[:, :2], axis=0))
    column = spec.column or ("dy_mm" if disp is not None else "dy_px")
    out["peaks_column"] = column
    try:
        series = load_series(res.files["targets"], column=column, target=tr.target)
        sp = amplitude_spectrum(series.values, series.fs_hz, window=spec.window, unit=series.unit)
        peaks = find_peaks(sp, n_peaks=spec.peaks, f_min_hz=spec.fmin_hz, f_max_hz=spec.fmax_hz,
                           min_prominence=spec.min_prominence)
    except OptivibError as exc:
        raise OptivibError(f"spectrum of {column}: {exc}") from None
    for j, (f, a) in enumerate(zip(peaks.f_hz[:_N_PEAKS], peaks.amplitude[:_N_PEAKS]), start=1):
        out[f"peak{j}_hz"], out[f"peak{j}_amplitude"] = float(f), float(a)
    return out


def run_batch(recordings: list[Recording], outroot: str | os.PathLike, *, cluster=None,
              progress: Callable[[int, int, int], None] | None = None) -> BatchResult:
    """Track every recording into ``outroot/<name>/`` (serially, or one task per recording on the Dask
    cluster of ``cluster``) and write ``outroot/summary.csv`` and ``summary.parquet`` after each one.

    ``progress(recordings_done, recordings_total, frames_done)``.  Recordings whose ``batch.json``
    holds the same input and settings hashes are skipped (their row is reused).  The output folders
    must be reachable from the workers under the same path (a shared file system on a cluster).

    Raises
    ------
    OptivibError
        ``outroot`` cannot be created or written; the cluster failed (a recording's own failure is
        its row, not an exception).
    """
    from ..io import ensure_output_dir

    root = ensure_output_dir(outroot)
    rows: dict[str, dict] = {}
    todo: list[tuple[Recording, str, str]] = []
    for rec in recordings:
        fp = input_fingerprint(rec.source)
        earlier = _earlier_run(root / rec.name)
        same_files = earlier is not None and earlier.get("input_fingerprint") == fp
        h = earlier["input_sha256"] if same_files and earlier.get("input_sha256") else input_sha256(rec.source)
        prev = _complete(earlier, root / rec.name, h, rec.settings_sha256)
        if prev is not None:
            rows[rec.name] = prev
        else:
            rows[rec.name] = _row(rec, status="pending", input_sha256=h)
            todo.append((rec, h, fp))
    n_skipped = len(recordings) - len(todo)
    files = {"csv": root / "summary.csv", "parquet": root / "summary.parquet"}
    order = [r.name for r in recordings]

    def publish():
        _write_summary(files, [rows[n] for n in order])

    publish()
    frames = sum(int(r["frames"] or 0) for r in rows.values())
    done = n_skipped
    if progress is not None:
        progress(done, len(recordings), frames)
    results = _run_serial(todo, root) if cluster is None else _run_on_cluster(cluster, todo, root)
    for row in results:
        rows[row["recording"]] = row
        publish()
        done += 1
        frames += int(row["frames"] or 0)
        if progress is not None:
            progress(done, len(recordings), frames)
        if row["status"] == "failed":
            log.warning("%s: %s", row["recording"], row["error"])
    n_failed = sum(r["status"] == "failed" for r in rows.values())
    return BatchResult(rows=[rows[n] for n in order], files=files, n_done=len(todo), n_skipped=n_skipped,
                       n_failed=n_failed)


def _run_serial(todo, root):
    for rec, h, fp in todo:
        yield run_one(rec, str(root / rec.name), h, fp)


def _run_on_cluster(client, todo, root):
    """One task per recording; with fewer recordings than workers, each recording in turn split into
    chunks across the cluster instead (as ``optivib track --workers``), so no worker idles."""
    from distributed import as_completed

    from ._cluster import n_workers

    if len(todo) < n_workers(client):
        for rec, h, fp in todo:
            yield run_one(rec, str(root / rec.name), h, fp, cluster=client)
        return

    futures = {client.submit(run_one, rec, str(root / rec.name), h, fp, key=f"optivib-batch-{rec.name}-{h[:8]}",
                             pure=False): rec for rec, h, fp in todo}
    try:
        for f in as_completed(list(futures), loop=client.loop):
            rec = futures[f]
            try:
                yield f.result()
            except Exception as exc:  # the task itself never raises: the cluster lost it (KilledWorker, ...)
                yield _row(rec, status="failed", error=f"lost on the cluster ({type(exc).__name__}: "
                                                      f"{' '.join(str(exc).split())[:200]})")
    finally:
        for f in futures:
            f.cancel()


def _earlier_run(folder: Path) -> dict | None:
    """The ``batch.json`` of an earlier run of a recording, or None."""
    try:
        row = json.loads((folder / "batch.json").read_text())
    except (OSError, ValueError):
        return None
    return row if isinstance(row, dict) else None


def _complete(row: dict | None, folder: Path, input_hash: str, settings_hash: str) -> dict | None:
    """The summary row of a complete earlier run (``row``, its ``batch.json``) of this recording with the
    same input and settings."""
    if (row is not None and row.get("status") in ("ok", "incomplete") and row.get("input_sha256") == input_hash
            and row.get("settings_sha256") == settings_hash and (folder / "run.json").is_file()):
        return {c: row.get(c) for c in SUMMARY_COLUMNS}
    return None


def _write_summary(files: dict, rows: list[dict]) -> None:
    import csv

    from ..io import atomic_path, atomic_write

    with atomic_write(files["csv"], newline="") as f:
        w = csv.writer(f)
        w.writerow(SUMMARY_COLUMNS)
        for r in rows:
            w.writerow(["" if r[c] is None else (f"{r[c]:.10g}" if isinstance(r[c], float) else r[c])
                        for c in SUMMARY_COLUMNS])
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        log.warning("summary.parquet needs pyarrow (pip install 'optivib[cluster]'); wrote summary.csv only")
        return
    text = {"recording", "input", "status", "error", "target", "peaks_column", "input_sha256", "settings_sha256"}
    types = {c: pa.string() if c in text else pa.int64() if c == "frames" else pa.float64() for c in SUMMARY_COLUMNS}
    table = pa.table({c: pa.array([r[c] for r in rows], type=types[c]) for c in SUMMARY_COLUMNS})
    with atomic_path(files["parquet"]) as tmp:
        pq.write_table(table, str(tmp))

