"""One self-contained HTML page per run folder: what an engineer sends on.

:func:`write_report` reads what ``optivib track`` wrote (``run.json``, ``targets.csv``) and draws,
into one file with every figure embedded (PNG data URIs; no script, no style sheet, no request
leaves the page): the input and its completeness; per target its validity (the reasons of the invalid
frames), median sigma and pixel-locking record; the displacement with its +-2 sigma band; the
amplitude spectrum with its peaks; the settings (the run's effective configuration); and every
other figure the folder holds (spectrum, damping, calibration, comparison, fusion: what the other
commands and the demo wrote there), with the tables of ``peaks.csv`` and ``damping.csv`` found beside them.
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
import os
import time
from pathlib import Path

import numpy as np

from .._errors import OptivibError

__all__ = ["write_report"]

_CSS = """
body{font:14px/1.45 system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:0 auto;max-width:1100px;padding:1.5em;
color:#1b1f24;background:#fff}
h1{font-size:1.6em;margin:.2em 0}h2{font-size:1.25em;border-bottom:1px solid #d0d7de;padding-bottom:.2em;margin-top:1.6em}
h3{font-size:1.05em;margin:1.2em 0 .4em}table{border-collapse:collapse;margin:.5em 0}
td,th{border:1px solid #d0d7de;padding:.25em .6em;text-align:left;vertical-align:top}th{background:#f6f8fa}
td.num{text-align:right;font-variant-numeric:tabular-nums}.bad{color:#b42318;font-weight:600}.ok{color:#1a7f37}
figure{margin:1em 0}figure img{max-width:100%;border:1px solid #d0d7de}figcaption{color:#57606a;font-size:.9em}
code{background:#f6f8fa;padding:0 .25em}.meta{color:#57606a}
"""


def write_report(run_dir: str | os.PathLike, output: str | os.PathLike | None = None) -> Path:
    """Write the HTML report of the run in ``run_dir`` to ``output`` (default ``run_dir/report.html``; its
    folder is created, when the page is written).

    Raises
    ------
    OptivibError
        ``run_dir`` holds no readable ``run.json`` or ``targets.csv`` of ``optivib track``, or the
        output cannot be written.
    """
    from ..io import atomic_write, ensure_output_dir

    run_dir = Path(run_dir)
    run = _read_run(run_dir)
    out = Path(output) if output is not None else run_dir / "report.html"
    if out.is_dir():
        raise OptivibError(f"-o {out}: is a folder, expected a file name")
    targets = _read_targets(run_dir / run.get("files", {}).get("targets", "targets.csv"))
    parts = [_header(run, run_dir), _input_section(run), _targets_section(run, targets)]
    parts += [_target_figures(name, rows, run) for name, rows in targets.items()]
    parts.append(_other_results(run_dir, out))
    parts.append(_settings_section(run))
    doc = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
           f"<meta name=\"viewport\" content=\"width=device-width,initial-scale=1\"><title>"
           f"{_e('optivib report: ' + Path(str(run['input'].get('source', run_dir))).name)}</title>"
           f"<style>{_CSS}</style></head><body>\n" + "\n".join(parts) + "\n</body></html>\n")
    ensure_output_dir(out.parent)
    with atomic_write(out) as f:
        f.write(doc)
    return out


# -- reading ------------------------------------------------------------------------------------------------------

def _read_run(run_dir: Path) -> dict:
    path = run_dir / "run.json"
    if not run_dir.is_dir():
        raise OptivibError(f"{run_dir}: no such run folder")
    try:
        run = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise OptivibError(f"{run_dir}: no run.json (expected the output folder of optivib track)") from None
    except (OSError, ValueError) as exc:
        raise OptivibError(f"{path}: not a readable run.json ({' '.join(str(exc).split())[:120]})") from None
    if not isinstance(run, dict) or not {"input", "frames", "targets"} <= set(run):
        raise OptivibError(f"{path}: not a run.json of optivib track (expected input, frames, targets)")
    return run


def _read_targets(path: Path) -> dict:
    """``{target: {column: array}}`` of a targets.csv (strings kept for ``reason``)."""
    from ..io._csvfile import read_csv_columns

    table = read_csv_columns(path, what="targets")
    need = ("t_s", "target", "dx_px", "dy_px", "sigma_px", "valid", "reason")
    if not len(table) or not set(need) <= set(table.header):
        raise OptivibError(f"{path}: not a targets.csv of optivib track (expected {', '.join(need)})")
    cols = {c: (np.asarray(table.text(c)) if c == "reason" else table.floats(c)) for c in table.header if c != "target"}
    return {name: {c: v[rows] for c, v in cols.items()} for name, rows in table.groups("target").items()}


# -- sections -----------------------------------------------------------------------------------------------------

def _e(x) -> str:
    return html.escape(str(x), quote=True)


def _table(header, rows, numeric=()) -> str:
    """An HTML table (cells already escaped); ``header`` None for a key-value table; the columns in
    ``numeric`` right-aligned."""
    head = "" if header is None else "<tr>" + "".join(f"<th>{_e(h)}</th>" for h in header) + "</tr>"
    body = "".join("<tr>" + "".join(f"<td class=\"num\">{c}</td>" if j in numeric else f"<td>{c}</td>"
                                     for j, c in enumerate(r)) + "</tr>" for r in rows)
    return f"<table>{head}{body}</table>"


def _header(run: dict, run_dir: Path) -> str:
    complete = run.get("complete", True)
    inp = run["input"]
    status = ("<span class=\"ok\">complete</span>" if complete else
              f"<span class=\"bad\">incomplete: {_e(inp.get('truncation_message') or 'the input ended early')}</span>")
    v = run.get("versions", {})
    return (f"<h1>{_e(Path(str(inp.get('source', run_dir))).name)}</h1>"
            f"<p class=\"meta\">optivib {_e(v.get('optivib', '?'))} · run folder <code>{_e(run_dir)}</code> · "
            f"report written {_e(time.strftime('%Y-%m-%d %H:%M:%S %Z'))} · {status}</p>")


def _input_section(run: dict) -> str:
    inp, fr, t = run["input"], run["frames"], run.get("timing", {})
    shape = inp.get("image_shape") or []
    rows = [["source", _e(inp.get("source"))],
            ["kind, codec", _e(", ".join(str(x) for x in (inp.get("kind"), inp.get("codec"), inp.get("codec_profile"))
                                         if x) + (" (lossy)" if inp.get("lossy") else ""))],
            ["image", _e(f"{shape[1]} x {shape[0]} px" if len(shape) == 2 else "-")],
            ["frame rate", _e(f"{inp['fps_hz']:.6g} Hz ({inp.get('fps_source')})" if inp.get("fps_hz") else "unknown")],
            ["frames tracked", _e(f"{fr.get('tracked')} (frames {fr.get('first')} to {fr.get('last')})")],
            ["skipped (undecodable)", _e(len(inp.get("skipped_frames") or []))],
            ["tracking time", _e(f"{t['elapsed_s']:.1f} s, {t['frames_per_s']:.1f} frames/s"
                                 if t.get("elapsed_s") and t.get("frames_per_s") else "-")]]
    par = run.get("parallel") or {}
    if par.get("mode") == "chunks":
        rows.append(["parallel", _e(f"{len(par['chunks'])} chunks on {par['workers']} Dask workers, "
                                    f"{len(par.get('repaired') or [])} tracked again")])
    geo = run.get("geometry")
    if geo:
        rows.append(["pixels to world", _e(", ".join(f"{k} {v}" for k, v in geo.items()
                                                      if v is not None and not isinstance(v, (dict, list))))])
    return "<h2>Input</h2>" + _table(None, rows)


def _targets_section(run: dict, targets: dict) -> str:
    info = {t["name"]: t for t in run["targets"]}
    rows = []
    for name, c in targets.items():
        t = info.get(name, {})
        ok = c["valid"] == 1
        n = ok.size
        reasons = {}
        for r in c["reason"][~ok]:
            reasons[r] = reasons.get(r, 0) + 1
        sig = np.nanmedian(c["sigma_px"][ok]) if ok.any() else math.nan
        sig_mm = np.nanmedian(c["sigma_mm"][ok]) if ok.any() and "sigma_mm" in c else math.nan
        rows.append([_e(name), _e(t.get("role", "")), _e(t.get("type", "")),
                     f"{int(ok.sum())} of {n} ({100 * ok.mean():.1f} %)" if n else "0",
                     _e(", ".join(f"{k} {v}" for k, v in sorted(reasons.items(), key=lambda kv: -kv[1])) or "-"),
                     f"{sig:.3g}" if math.isfinite(sig) else "-",
                     f"{sig_mm:.3g}" if math.isfinite(sig_mm) else "-",
                     _locking(t.get("pixel_locking"), t.get("systematic_px"), t.get("prefilter_choice"))])
    return ("<h2>Targets</h2>" + _table(["target", "role", "type", "valid frames", "invalid: reasons",
                                         "median σ (px)", "median σ (mm)", "pixel locking per axis"],
                                        rows, numeric=(3, 5, 6)) +
            "<p class=\"meta\">σ is the per-frame standard deviation of each coordinate; the pixel-locking "
            "column says what the record let the tracker measure and remove of its sub-pixel bias.</p>")


def _locking(record: dict | None, systematic, choice: dict | None = None) -> str:
    """Per axis: the bias removed, or why nothing was, and the systematic sigma added (px); which registration
    the record chose (checkerboard: with the anti-aliasing filter or without)."""
    if not record:
        return "-"
    axes = record.get("axes") or []
    syst = systematic if isinstance(systematic, (list, tuple)) else [systematic] * len(axes)
    out = []
    for name, a, s in zip("xy", axes, syst):
        text = (f"removed {a['amplitude_px']:.2g} px" if a.get("applied") else
                f"kept: {a.get('not_applied') or 'not measurable'}")
        if s:
            text += f"; systematic σ {s:.2g} px"
        out.append(f"{name}: {_e(text)}")
    if choice:
        out.append(_e(f"registration: {choice.get('chosen')}"
                      + (" (anti-aliasing filter σ " + f"{choice['prefilter_sigma_px']:.2g} px)"
                         if choice.get("chosen") == "prefiltered" and choice.get("prefilter_sigma_px") else "")))
    return "<br>".join(out) or _e(record.get("not_applied") or "-")


def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _figure(src: str, caption: str) -> str:
    return f"<figure><img alt=\"{_e(caption)}\" src=\"{src}\"><figcaption>{_e(caption)}</figcaption></figure>"


def _target_figures(name: str, c: dict, run: dict) -> str:
    from ..signal import amplitude_spectrum, find_peaks
    from ._displacement_plots import plot_displacement
    from ._spectrum_plots import plot_spectrum

    unit = "mm" if "dy_mm" in c and np.isfinite(c["dy_mm"]).any() else "px"
    ok = c["valid"] == 1
    out = [f"<h2>{_e(name)}</h2>"]
    if ok.sum() < 2:
        return out[0] + "<p class=\"bad\">fewer than two valid frames: nothing to draw</p>"
    t = c["t_s"]
    sigma = c[f"sigma_{unit}"]
    for axis in ("dx", "dy"):
        y = np.where(ok, c[f"{axis}_{unit}"], np.nan)
        fig = plot_displacement(t, y, np.where(ok, sigma, np.nan), ylabel=f"{axis} ({unit})",
                                title=f"{name}: {axis} with its ±2σ band")
        out.append(_figure(_png(fig), f"{name}: {axis} ({unit}) over time, valid frames, ±2σ band"))
    # the spectrum of the valid stretch (gaps filled linearly, as optivib spectrum does)
    tv = t[ok]
    if tv.size >= 16 and np.ptp(tv) > 0:
        fs = (tv.size - 1) / np.ptp(tv)
        tu = tv[0] + np.arange(int(np.floor(np.ptp(tv) * fs)) + 1) / fs
        rows = []
        for axis in ("dx", "dy"):
            yu = np.interp(tu, tv, c[f"{axis}_{unit}"][ok])
            try:
                sp = amplitude_spectrum(yu, fs, unit=unit)
                pk = find_peaks(sp, n_peaks=5)
            except OptivibError as exc:
                out.append(f"<p class=\"meta\">{axis}: no spectrum ({_e(exc)})</p>")
                continue
            fig = plot_spectrum(sp, pk, title=f"{name}: {axis} spectrum")
            out.append(_figure(_png(fig), f"{name}: amplitude spectral density of {axis} ({unit}), peaks marked"))
            nd = max(0, int(math.ceil(-math.log10(fs / tu.size / 10.0))))
            rows += [[axis, str(k + 1), f"{f:.{nd}f}", f"{a:.4g}"] for k, (f, a) in enumerate(zip(pk.f_hz, pk.amplitude))]
        if rows:
            out.append(f"<h3>Peaks (resolution {fs / tu.size:.3g} Hz)</h3>"
                       + _table(["axis", "rank", "f (Hz)", f"amplitude ({unit})"], rows, numeric=(1, 2, 3)))
    return "\n".join(out)


def _other_results(run_dir: Path, out: Path) -> str:
    """Figures and result tables other commands (and the demo) wrote into the folder or a subfolder."""
    from ..io._csvfile import read_csv_rows

    pngs = sorted(p for p in [*run_dir.glob("*.png"), *run_dir.glob("*/*.png")] if p.is_file())
    tables = sorted(p for p in [*run_dir.glob("peaks.csv"), *run_dir.glob("*/peaks.csv"),
                                *run_dir.glob("damping.csv"), *run_dir.glob("*/damping.csv")] if p.is_file())
    if not pngs and not tables:
        return ""
    parts = ["<h2>Further results in the folder</h2>"]
    for p in tables:
        header, rows = read_csv_rows(p)
        parts.append(f"<h3>{_e(p.relative_to(run_dir))}</h3>" +
                     _table(header, [[_e(x) for x in r] for _, r in rows[:50]], numeric=range(len(header))))
    for p in pngs:
        src = "data:image/png;base64," + base64.b64encode(p.read_bytes()).decode("ascii")
        parts.append(_figure(src, str(p.relative_to(run_dir))))
    return "\n".join(parts)


def _settings_section(run: dict) -> str:
    cfg = run.get("config") or {}
    rows = []
    for sec, values in cfg.items():
        for k, v in (values or {}).items():
            if v is not None and v != [] and v != "":
                rows.append([_e(f"{sec}.{k}"), _e(json.dumps(v) if isinstance(v, (list, dict)) else v)])
    return ("<h2>Settings</h2><p class=\"meta\">The run's effective configuration (<code>optivib track --config "
            "run.json</code> repeats it); unset keys left out.</p>" + _table(["key", "value"], rows))
