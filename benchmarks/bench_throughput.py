"""Throughput of ``optivib track``: 1080p H.264 against decoding alone, and given points against pyidi.

Four cases (``--case``, default ``all``), each rendered once by :mod:`optivib.synth` (or, for
``points``, by an exact Fourier shift) with a known ground truth and cached in
``benchmarks/.cache/``:

* ``checkerboard24`` / ``checkerboard40``: a 4x4-square checkerboard marker (24 or 40 px squares)
  moving by a few pixels on a static textured background, 1920x1080, noise sigma 2 grey levels,
  encoded with libx264 (yuv420p, preset "medium" - libx264's own default, not write_video's
  "ultrafast" - crf 18) through :func:`optivib.synth.write_video`;
* ``circles``: four circular targets (40 px discs on light plates), each on its own sinusoid, on
  the same kind of background and encoding;
* ``points``: a 640x480 band-limited speckle texture translated by an exact Fourier phase ramp, 800
  frames, 8-bit, noise sigma 2, as a ``.npy`` stack; 16 given points (``--target points``).

The video cases time, interleaved, ``--repeats`` times each: decoding alone
(:func:`optivib.io.open_video`, ``prefetch=0`` and ``4``), the tracker on frames already in memory
(the checkerboard also without the second registration, unfiltered, that the record chooses from),
``measure_video`` (the library call behind ``optivib track``, end to end) and the command line in a
subprocess; the ratio is to the faster decode-only run (target >= 0.9).  The points case times
pyidi 1.4's ``LucasKanade.get_displacements`` (same stack, same points, 21 px window, after a JIT
warm-up; run by ``_pyidi_lk.py`` in pyidi's own venv) against ``track_features`` in memory,
``measure_video`` and the command line; the ratio is to pyidi (target >= 5 for the command line).
Every mode's result is checked against the ground truth; a broken result fails the run (exit 1).

Run::

    /tmp/venv/bin/python benchmarks/bench_throughput.py [--case all] [--repeats 3] [--pyidi-python /tmp/bench-venv/bin/python]
"""

from __future__ import annotations

import argparse
import cProfile
import csv
import io
import json
import os
import pstats
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import (BENCH_DIR, CACHE_DIR, OtherCpuLoad, format_table, load_average, metadata,  # noqa: E402
                     param_hash, write_json)

CASES = ("points", "checkerboard24", "checkerboard40", "circles")
DEFAULT_FRAMES = {"points": 800, "checkerboard24": 600, "checkerboard40": 600, "circles": 600}
TARGET_RATIO = 0.9        # video cases: frames/s of optivib / frames/s of decoding alone
TARGET_PYIDI_RATIO = 5.0  # points: frames/s of the optivib command line / frames/s of pyidi
# sanity limits: a run whose tracker result breaks one of these fails (exit status 1)
MIN_VALID = 0.9
VIDEO_MAX_OFFSET_PX = 0.2    # |mean error| of a target against the truth (H.264 at crf 18: ~0.03 px)
VIDEO_MAX_SCATTER_PX = 0.1   # RMS about the mean (crf 18: ~0.03 px)
POINTS_RMS_FACTOR = 4.0      # points: RMS error <= this x sqrt(2) x the Cramer-Rao bound of a window
POINTS_WINDOW_PX = 21
PYIDI_DEFAULT_PYTHON = Path("/tmp/bench-venv/bin/python")


# ---------------------------------------------------------------------------
# the recordings
# ---------------------------------------------------------------------------

def scene_params(args, square_px: float = 24.0) -> dict:
    """Checkerboard scene (24 px squares: the same parameters, hence the same cached video, as before)."""
    w, h = args.size
    return dict(size_wh=[w, h], n_frames=args.frames_of("checkerboard"), fps_hz=60.0, square_px=float(square_px),
                squares=[4, 4], amplitude_px=[2.0, 1.2], f_hz=[3.0, 4.7], phase_rad=[0.0, 0.5], noise_sigma=2.0,
                blur_sigma_px=0.7, n_background_rects=int(round(400 * w * h / (1920 * 1080))),
                seed=args.seed, codec="libx264", crf=args.crf, preset=args.preset, pix_fmt="yuv420p",
                renderer=2)  # 2: target plates occlude the background texture


def _texture(rng, w: int, h: int, n: int, keep_out: list[tuple[tuple[float, float], float]]) -> list:
    """``n`` random blurred-rectangle texture patches that stay out of the ``(centre, half side)`` boxes."""
    from optivib.synth import Rectangle

    rects = []
    while len(rects) < n:
        rw, rh = rng.uniform(4, 120, 2)
        x0, y0 = rng.uniform(-rw, w), rng.uniform(-rh, h)
        if any(x0 < c[0] + half and x0 + rw > c[0] - half and y0 < c[1] + half and y0 + rh > c[1] - half
               for c, half in keep_out):
            continue
        rects.append(Rectangle(x0, y0, x0 + rw, y0 + rh, float(rng.uniform(-30, 30))))
    return rects


def build_scene(p: dict):
    """The checkerboard recording described by ``p`` (see :func:`scene_params`)."""
    from optivib.synth import CheckerboardTarget, Scene, sinusoid

    w, h = p["size_wh"]
    # note: SeedSequence([seed, 1]) is also the noise seed of frame 1 (Scene uses [seed, k]); kept so
    # that the 24 px video (and its numbers) stay those of earlier runs
    rng = np.random.default_rng([p["seed"], 1])
    sq = p["square_px"]
    center = (0.37 * w + 0.3, 0.55 * h + 0.45)
    # board (4 squares) + quiet zone (1 square each side) + motion margin: keep the texture out of it
    half = (p["squares"][0] / 2 + 1) * sq + max(p["amplitude_px"]) + 8
    rects = _texture(rng, w, h, p["n_background_rects"], [(center, half)])
    target = CheckerboardTarget(center_xy_px=center, squares=tuple(p["squares"]), square_px=sq,
                                trajectory=sinusoid(p["amplitude_px"], p["f_hz"], p["phase_rad"]))
    return Scene(image_shape=(h, w), targets=(target,), n_frames=p["n_frames"], fps_hz=p["fps_hz"],
                 background_rects=tuple(rects), blur_sigma_px=p["blur_sigma_px"], noise_sigma=p["noise_sigma"],
                 bit_depth=8, seed=p["seed"])


def circle_params(args) -> dict:
    w, h = args.size
    return dict(kind="circles", size_wh=[w, h], n_frames=args.frames_of("circles"), fps_hz=60.0,
                diameter_px=40.0, plate_factor=2.2, dark=30.0, light=220.0,
                centers_frac=[[0.25, 0.28], [0.74, 0.30], [0.27, 0.71], [0.72, 0.69]],
                center_subpx=[[0.31, 0.62], [0.77, 0.18], [0.45, 0.93], [0.06, 0.37]],
                amplitude_px=[[2.0, 1.2], [1.5, 2.2], [2.6, 0.8], [1.0, 1.8]],
                f_hz=[[3.0, 4.7], [2.3, 3.9], [5.1, 1.7], [1.3, 6.2]],
                phase_rad=[[0.0, 0.5], [1.0, 0.2], [0.4, 2.0], [2.5, 1.1]],
                noise_sigma=2.0, blur_sigma_px=0.7, n_background_rects=int(round(400 * w * h / (1920 * 1080))),
                seed=args.seed, codec="libx264", crf=args.crf, preset=args.preset, pix_fmt="yuv420p", renderer=1)


def build_circle_scene(p: dict):
    """Four circular targets on a textured background (see :func:`circle_params`)."""
    from optivib.synth import CircleTarget, Scene, sinusoid

    w, h = p["size_wh"]
    rng = np.random.default_rng([p["seed"], 1, 2])  # not [seed, k]: that is frame k's noise
    d = p["diameter_px"]
    targets, keep_out = [], []
    for i, (fr, sub, a, f, ph) in enumerate(zip(p["centers_frac"], p["center_subpx"], p["amplitude_px"],
                                                 p["f_hz"], p["phase_rad"])):
        c = (round(fr[0] * w) + sub[0], round(fr[1] * h) + sub[1])
        targets.append(CircleTarget(center_xy_px=c, diameter_px=d, dark=p["dark"], light=p["light"],
                                    plate_px=p["plate_factor"] * d, trajectory=sinusoid(a, f, ph), name=f"c{i + 1}"))
        keep_out.append((c, p["plate_factor"] * d / 2 + max(a) + 8))
    rects = _texture(rng, w, h, p["n_background_rects"], keep_out)
    return Scene(image_shape=(h, w), targets=tuple(targets), n_frames=p["n_frames"], fps_hz=p["fps_hz"],
                 background_rects=tuple(rects), blur_sigma_px=p["blur_sigma_px"], noise_sigma=p["noise_sigma"],
                 bit_depth=8, seed=p["seed"])


def cached_video(scene, p: dict, prefix: str = "throughput") -> tuple[Path, float | None]:
    """Path of the encoded recording (rendered and encoded if not cached) and the encode time (None if cached)."""
    from optivib.synth import write_video

    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    path = CACHE_DIR / f"{prefix}_{param_hash(p)}.mp4"
    if path.exists():
        return path, None
    tmp = path.with_name(path.stem + ".partial.mp4")
    t0 = time.perf_counter()
    write_video(scene, tmp, codec=p["codec"], crf=p["crf"], preset=p["preset"], pix_fmt=p["pix_fmt"])
    elapsed = time.perf_counter() - t0
    os.replace(tmp, path)
    return path, elapsed


# -- points: an exactly translated, band-limited speckle -------------------------------------------

def points_params(args, n_frames: int) -> dict:
    w, h = 640, 480
    xs = np.rint(np.linspace(80, w - 80, 4))
    ys = np.rint(np.linspace(80, h - 80, 4))
    return dict(kind="speckle-fourier", size_wh=[w, h], n_frames=int(n_frames), fps_hz=60.0,
                grain_sigma_px=1.5, cutoff_cycles_per_px=0.4, mean_grey=128.0, std_grey=24.0,
                amplitude_px=[2.5, 1.5], f_hz=[3.0, 4.7], phase_rad=[0.0, 0.5], noise_sigma=2.0, bit_depth=8,
                seed=args.seed, points_xy=[[float(x), float(y)] for y in ys for x in xs], renderer=1)


def _speckle_spectrum(p: dict):
    """Half spectrum (rfft2) of the speckle at zero shift and its frequency grids (cycles/px)."""
    w, h = p["size_wh"]
    rng = np.random.default_rng([p["seed"], 7, 1])  # not [seed, k]: the noise of frame k uses [seed, 7, 2, k]
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.rfftfreq(w)[None, :]
    f2 = fx ** 2 + fy ** 2
    filt = np.exp(-2.0 * (np.pi * p["grain_sigma_px"]) ** 2 * f2)  # Gaussian grain of sigma grain_sigma_px
    filt[f2 > p["cutoff_cycles_per_px"] ** 2] = 0.0                  # strictly band-limited: the shift is exact
    filt[0, 0] = 0.0
    spec = np.fft.rfft2(rng.normal(size=(h, w))) * filt
    spec *= p["std_grey"] / np.fft.irfft2(spec, s=(h, w)).std()
    return spec, fx, fy


def speckle_shift_xy(p: dict, t_s: np.ndarray) -> np.ndarray:
    """Displacement of the texture at times ``t_s``, ``(n, 2)`` px (x, y)."""
    t = np.asarray(t_s, float)[:, None]
    return np.asarray(p["amplitude_px"]) * np.sin(2 * np.pi * np.asarray(p["f_hz"]) * t + np.asarray(p["phase_rad"]))


def points_truth(p: dict) -> np.ndarray:
    """True displacement of every point relative to frame 0, ``(n_frames, 2)`` px (rigid motion: all alike)."""
    d = speckle_shift_xy(p, np.arange(p["n_frames"]) / p["fps_hz"])
    return d - d[:1]


def points_bound(p: dict) -> dict:
    """Cramer-Rao bound of a translation of each point's window in one frame (noise + 8-bit quantisation)."""
    spec, fx, fy = _speckle_spectrum(p)
    w, h = p["size_wh"]
    d0 = speckle_shift_xy(p, np.zeros(1))[0]
    ramp = np.exp(-2j * np.pi * (fx * d0[0] + fy * d0[1]))
    gx = np.fft.irfft2(spec * ramp * (2j * np.pi * fx), s=(h, w))
    gy = np.fft.irfft2(spec * ramp * (2j * np.pi * fy), s=(h, w))
    var = p["noise_sigma"] ** 2 + (1.0 / 12.0 if p["bit_depth"] == 8 else 0.0)
    half = POINTS_WINDOW_PX // 2
    per_point = []
    for x, y in p["points_xy"]:
        sl = (slice(int(y) - half, int(y) + half + 1), slice(int(x) - half, int(x) + half + 1))
        a, b = gx[sl].ravel(), gy[sl].ravel()
        fisher = np.array([[a @ a, a @ b], [a @ b, b @ b]]) / var
        per_point.append(float(np.sqrt(np.mean(np.diag(np.linalg.inv(fisher))))))
    rms = float(np.sqrt(np.mean(np.square(per_point))))
    return {"per_point_px": per_point, "rms_px": rms, "window_px": POINTS_WINDOW_PX,
            "note": "per axis, one frame; a displacement against one noisy reference frame has ~sqrt(2) x this"}


def cached_points_video(p: dict) -> tuple[Path, float | None, int]:
    """The ``.npy`` stack (rendered if not cached), the render time (None if cached) and the clipped pixels."""
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    path = CACHE_DIR / f"points_{param_hash(p)}.npy"
    meta = path.with_suffix(".json")
    if path.exists() and meta.exists():
        return path, None, int(json.loads(meta.read_text())["clipped_pixels"])
    w, h = p["size_wh"]
    n = p["n_frames"]
    spec, fx, fy = _speckle_spectrum(p)
    shifts = speckle_shift_xy(p, np.arange(n) / p["fps_hz"])
    tmp = path.with_name(path.stem + ".partial.npy")
    t0 = time.perf_counter()
    out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.uint8, shape=(n, h, w))
    clipped = 0
    for k in range(n):
        dx, dy = shifts[k]
        img = np.fft.irfft2(spec * np.exp(-2j * np.pi * (fx * dx + fy * dy)), s=(h, w)) + p["mean_grey"]
        img += np.random.default_rng([p["seed"], 7, 2, k]).normal(0.0, p["noise_sigma"], img.shape)
        q = np.rint(img)
        clipped += int(np.count_nonzero((q < 0) | (q > 255)))
        out[k] = np.clip(q, 0, 255).astype(np.uint8)
        if (k + 1) % 1000 == 0:
            print(f"  rendered {k + 1}/{n} speckle frames", file=sys.stderr)
    out.flush()
    del out
    elapsed = time.perf_counter() - t0
    os.replace(tmp, path)
    meta.write_text(json.dumps({"params": p, "clipped_pixels": clipped, "render_s": elapsed}))
    return path, elapsed, clipped


# ---------------------------------------------------------------------------
# the timed runs
# ---------------------------------------------------------------------------

def run_decode(path: Path, prefetch: int) -> tuple[int, float]:
    from optivib.io import open_video

    t0 = time.perf_counter()
    n = 0
    with open_video(path, prefetch=prefetch) as src:
        for fr in src:
            fr.image[0, 0]  # touch the pixels
            n += 1
    return n, time.perf_counter() - t0


def optivib_command() -> list[str]:
    exe = Path(sys.executable).parent / "optivib"
    if exe.exists():
        return [str(exe)]
    found = shutil.which("optivib")
    if found:
        return [found]
    return [sys.executable, "-c", "import sys; from optivib.cli.main import main; sys.exit(main())"]


def run_cli(path: Path, outdir: Path, extra: list[str]) -> tuple[int, float, list[dict]]:
    cmd = optivib_command() + ["-q", "track", str(path), *extra, "-o", str(outdir)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    elapsed = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()}")
    n = json.loads((outdir / "run.json").read_text())["frames"]["tracked"]
    return n, elapsed, read_targets_csv(outdir / "targets.csv")


def read_targets_csv(path: Path) -> list[dict]:
    """``targets.csv`` of the command line as per-target series (frame, xy, dxy, valid)."""
    rows: dict[str, list] = {}
    with open(path, newline="") as f:
        for r in csv.DictReader(f):
            rows.setdefault(r["target"], []).append(
                (int(r["frame"]), float(r["x_px"]), float(r["y_px"]), float(r["dx_px"]), float(r["dy_px"]),
                 r["valid"].strip() in ("1", "true", "True")))
    out = []
    for name, rs in rows.items():
        a = np.array([r[:5] for r in rs], float)
        out.append({"name": name, "frame": a[:, 0].astype(int), "xy": a[:, 1:3], "dxy": a[:, 3:5],
                    "valid": np.array([r[5] for r in rs], bool)})
    return out


def series(tracks_list) -> list[dict]:
    """Tracks objects as per-target series (frame, xy, dxy, valid)."""
    return [{"name": t.target, "frame": np.asarray(t.frame, int), "xy": t.target_xy_px, "dxy": t.target_dxy_px,
             "valid": np.asarray(t.target_valid, bool)} for t in tracks_list]


def _profile_rows(prof: cProfile.Profile, top: int) -> dict:
    st = pstats.Stats(prof, stream=io.StringIO())

    def short(key):
        file, line, name = key
        if file == "~":
            return name
        parts = Path(file).parts
        for anchor in ("optivib", "site-packages", "lib"):
            if anchor in parts:
                i = len(parts) - 1 - parts[::-1].index(anchor)
                file = "/".join(parts[i + (anchor != "optivib"):])
                break
        return f"{file}:{line}({name})"

    rows = [{"function": short(key), "ncalls": nc, "tottime_s": tt, "cumtime_s": ct}
            for key, (cc, nc, tt, ct, _callers) in st.stats.items()]
    return {"top_cumulative": sorted(rows, key=lambda r: -r["cumtime_s"])[:top],
            "top_tottime": sorted(rows, key=lambda r: -r["tottime_s"])[:top]}


def profile_call(fn, top: int = 15) -> dict:
    """One cProfile run of ``fn()`` (main thread only: a prefetch decoder thread is not seen)."""
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    fn()
    prof.disable()
    return {"wall_s": time.perf_counter() - t0, **_profile_rows(prof, top)}


# ---------------------------------------------------------------------------
# checks against the ground truth
# ---------------------------------------------------------------------------

def video_check(ser: list[dict], scene, expected_targets: int) -> dict:
    """Valid fraction, offset and scatter of each tracked target's position against the truth (video cases)."""
    truths = [scene.target_xy_px(i) for i in range(len(scene.targets))]
    per = []
    used = set()
    for s in ser:
        ok = s["valid"]
        if not ok.any():
            per.append({"name": s["name"], "valid_fraction": 0.0})
            continue
        k0 = int(np.flatnonzero(ok)[0])
        i = int(np.argmin([np.hypot(*(s["xy"][k0] - tr[s["frame"][k0]])) for tr in truths]))  # nearest true target
        used.add(i)
        e = (s["xy"] - truths[i][s["frame"]])[ok]
        per.append({"name": s["name"], "truth_index": i, "valid_fraction": float(ok.mean()),
                    "offset_px": e.mean(axis=0), "rms_about_mean_px": e.std(axis=0),
                    "rms_px": float(np.sqrt(np.mean(e ** 2)))})
    good = [c for c in per if "offset_px" in c]
    out = {"targets": per, "n_targets": len(ser), "expected_targets": expected_targets,
           "distinct_truths": len(used),
           "valid_fraction": min((c["valid_fraction"] for c in per), default=0.0) if len(ser) else 0.0,
           "max_abs_offset_px": max((float(np.max(np.abs(c["offset_px"]))) for c in good), default=np.nan),
           "rms_about_mean_px": float(np.sqrt(np.mean([np.mean(c["rms_about_mean_px"] ** 2) for c in good])))
           if good else np.nan,
           "rms_px": float(np.sqrt(np.mean([c["rms_px"] ** 2 for c in good]))) if good else np.nan}
    problems = []
    if len(ser) != expected_targets or len(used) != expected_targets:
        problems.append(f"{len(ser)} targets tracked ({len(used)} distinct), expected {expected_targets}")
    if out["valid_fraction"] < MIN_VALID:
        problems.append(f"valid fraction {out['valid_fraction']:.3f} < {MIN_VALID}")
    if not out["max_abs_offset_px"] <= VIDEO_MAX_OFFSET_PX:
        problems.append(f"offset {out['max_abs_offset_px']:.4f} px > {VIDEO_MAX_OFFSET_PX} px")
    if not out["rms_about_mean_px"] <= VIDEO_MAX_SCATTER_PX:
        problems.append(f"RMS about mean {out['rms_about_mean_px']:.4f} px > {VIDEO_MAX_SCATTER_PX} px")
    out["problems"] = problems
    return out


def points_check(ser: list[dict], truth: np.ndarray, n_points: int, bound_px: float) -> dict:
    """Error of each point's displacement against the truth, over frames 1.. (frame 0 is the reference)."""
    errs, scat, valid = [], [], []
    for s in ser:
        keep = s["frame"] > 0
        ok = s["valid"][keep] & np.all(np.isfinite(s["dxy"][keep]), axis=1)
        valid.append(float(ok.mean()) if ok.size else 0.0)
        e = (s["dxy"][keep] - truth[s["frame"][keep]])[ok]
        if len(e):
            errs.append(e)
            scat.append(e - e.mean(axis=0))
    e_all = np.concatenate(errs) if errs else np.empty((0, 2))
    s_all = np.concatenate(scat) if scat else np.empty((0, 2))
    limit = POINTS_RMS_FACTOR * np.sqrt(2.0) * bound_px
    out = {"n_points": len(ser), "valid_fraction": min(valid) if valid else 0.0,
           "valid_fraction_mean": float(np.mean(valid)) if valid else 0.0,
           "rms_px": float(np.sqrt(np.mean(e_all ** 2))) if len(e_all) else np.nan,
           "rms_xy_px": np.sqrt(np.mean(e_all ** 2, axis=0)) if len(e_all) else [np.nan, np.nan],
           "offset_xy_px": e_all.mean(axis=0) if len(e_all) else [np.nan, np.nan],
           "rms_about_mean_px": float(np.sqrt(np.mean(s_all ** 2))) if len(s_all) else np.nan,
           "max_abs_error_px": float(np.max(np.abs(e_all))) if len(e_all) else np.nan,
           "rms_limit_px": float(limit)}
    problems = []
    if len(ser) != n_points:
        problems.append(f"{len(ser)} points tracked, expected {n_points}")
    if out["valid_fraction"] < MIN_VALID:
        problems.append(f"valid fraction {out['valid_fraction']:.3f} < {MIN_VALID} (worst point)")
    if not out["rms_px"] <= limit:
        problems.append(f"RMS error {out['rms_px']:.4f} px > {limit:.4f} px "
                        f"({POINTS_RMS_FACTOR:g} x sqrt(2) x the bound {bound_px:.4f} px)")
    out["problems"] = problems
    return out


# ---------------------------------------------------------------------------
# the cases
# ---------------------------------------------------------------------------

def _fmt(v, spec="{:.4f}"):
    return "" if v is None or (isinstance(v, float) and not np.isfinite(v)) else spec.format(v)


def _other_line(other_cores):
    if other_cores is None:
        return ""
    return (f"other processes used {other_cores:.2f} of the {os.cpu_count()} CPUs during the timed runs"
            + (" - the machine was shared: timings are pessimistic and noisy" if other_cores > 0.2 else ""))


def _print_profile(profile: dict, titles: dict) -> None:
    for key, prof in profile.items():
        print(f"\ncProfile of {titles.get(key, key)}; one run, {prof['wall_s']:.1f} s wall under the profiler; "
              "top 15 by cumulative time:")
        prow = [[r["function"], r["ncalls"], f"{r['tottime_s']:.2f}", f"{r['cumtime_s']:.2f}"]
                for r in prof["top_cumulative"]]
        print(format_table(["function", "ncalls", "tottime s", "cumtime s"], prow, align="lrrr"))


def _timed_series(run) -> tuple[int, float, list]:
    """``(frames, seconds, series)`` of one tracking call ``run()`` (its tracks as :func:`series`)."""
    t0 = time.perf_counter()
    res = series(run())
    dt = time.perf_counter() - t0
    return int(max(len(s["frame"]) for s in res)), dt, res


def _modes(first: list, mem_mode: str, args) -> list:
    """The timed modes of a case: ``first``, then the in-memory tracker, measure_video and the CLI."""
    return first + ([] if args.no_memory else [mem_mode]) + ["measure_video (= optivib track)"] + \
        ([] if args.no_cli else ["optivib -q track (subprocess)"])


def _stream_info(path: Path) -> dict:
    try:
        import av
        with av.open(str(path)) as c:
            s = c.streams.video[0]
            return {"codec": s.codec_context.name, "pix_fmt": s.codec_context.pix_fmt,
                    "profile": s.codec_context.profile, "bit_rate": c.bit_rate, "frames_declared": s.frames}
    except Exception as exc:  # noqa: BLE001 - informative only
        return {"error": str(exc)}


def _rel(path: Path) -> str:
    return str(path.relative_to(BENCH_DIR.parent)) if path.is_relative_to(BENCH_DIR.parent) else str(path)


def run_video_case(case: str, args) -> dict:
    """checkerboard24 / checkerboard40 / circles: optivib against decoding alone."""
    from optivib.config import MeasureConfig
    from optivib.measure import measure_video
    from optivib.track import CheckerboardTracker, run_trackers, track_checkerboard, track_circles

    if case.startswith("checkerboard"):
        p = scene_params(args, square_px=float(case[len("checkerboard"):]))
        scene = build_scene(p)
        prefix, n_targets, tracker = "throughput", 1, "track_checkerboard"
        track_mem = lambda frames: [track_checkerboard(frames, (3, 3))]  # noqa: E731
        # the same without the second registration (no anti-aliasing filter) that the record chooses from
        track_filtered = lambda frames: run_trackers(frames, [CheckerboardTracker((3, 3), choose_prefilter=False)])[0]  # noqa: E731
        config = MeasureConfig().updated({"target": {"board": "3x3"}, "scale": {"mm_per_px": 1.0}})
        measure = lambda path, out: measure_video(path, out, config).tracks  # noqa: E731
        cli_extra = ["--board", "3x3", "--scale", "1"]
        title = (f"checkerboard of 4x4 squares of {p['square_px']:g} px on a textured background, "
                 f"{p['amplitude_px'][0]:g} / {p['amplitude_px'][1]:g} px sinusoid")
    else:
        p = circle_params(args)
        scene = build_circle_scene(p)
        prefix, n_targets, tracker = "throughput_circles", len(scene.targets), "track_circles"
        track_mem = lambda frames: track_circles(frames, n_targets=n_targets)  # noqa: E731
        track_filtered = None
        config = MeasureConfig().updated({"target": {"type": "circle"}, "circle": {"n_targets": n_targets},
                                          "scale": {"mm_per_px": 1.0}})
        measure = lambda path, out: measure_video(path, out, config).tracks  # noqa: E731
        cli_extra = ["--target", "circle", "--circles", str(n_targets), "--scale", "1"]
        title = (f"{n_targets} circular targets ({p['diameter_px']:g} px discs on {p['plate_factor']:g}x plates), "
                 f"each on its own sinusoid of 0.8-2.6 px, textured background")
    path, encode_s = cached_video(scene, p, prefix)
    size_mb = path.stat().st_size / 1e6
    w, h = p["size_wh"]
    n_frames = p["n_frames"]
    print(f"[{case}] video: {_rel(path)} ({w}x{h}, {n_frames} frames, libx264 {p['preset']} crf {p['crf']}, "
          f"{size_mb:.1f} MB" + (f", rendered+encoded in {encode_s:.0f} s" if encode_s is not None else ", cached")
          + ")", file=sys.stderr)
    stream_info = _stream_info(path)

    mem_mode = f"{tracker} (frames in memory)"
    filtered_mode = f"{tracker}, filtered registration only (frames in memory)"
    modes = _modes(["decode, prefetch=0", "decode, prefetch=4"], mem_mode, args)
    if track_filtered is not None and not args.no_memory:
        modes.insert(modes.index(mem_mode), filtered_mode)
    times: dict[str, list[float]] = {m: [] for m in modes}
    counts: dict[str, int] = {}
    checks: dict[str, dict] = {}

    frames_mem = None
    if not args.no_memory:
        from optivib.io import open_video

        with open_video(path) as src:
            frames_mem = list(src)

    load_start = load_average()
    other = OtherCpuLoad()
    tmp = Path(tempfile.mkdtemp(prefix="optivib-bench-"))
    profile = None
    try:
        for r in range(args.repeats):  # interleaved, so slow drifts of the machine hit every mode alike
            for m in modes:
                res = None
                if m.startswith("decode"):
                    n, dt = run_decode(path, 0 if "=0" in m else 4)
                elif m == mem_mode:
                    n, dt, res = _timed_series(lambda: track_mem(frames_mem))
                elif m == filtered_mode:
                    n, dt, res = _timed_series(lambda: track_filtered(frames_mem))
                elif m.startswith("measure_video"):
                    n, dt, res = _timed_series(lambda: measure(path, tmp / f"measure{r}"))
                else:
                    n, dt, res = run_cli(path, tmp / f"cli{r}", cli_extra)
                if res is not None and m not in checks:
                    checks[m] = video_check(res, scene, n_targets)
                counts[m] = n
                times[m].append(dt)
                print(f"  [{case}] repeat {r + 1}/{args.repeats}: {m}: {n} frames in {dt:.2f} s", file=sys.stderr)
        other_cores = other.cores()
        if args.profile:
            profile = {"measure_video": profile_call(lambda: measure(path, tmp / "profile"))}
            if frames_mem is not None:
                profile["in_memory"] = profile_call(lambda: track_mem(frames_mem))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        frames_mem = None
    load_end = load_average()

    med = {m: float(np.median(times[m])) for m in modes}
    fps = {m: counts[m] / med[m] for m in modes}
    ref_mode = max(modes[:2], key=lambda m: fps[m])
    rows, results = [], []
    for m in modes:
        ratio = fps[m] / fps[ref_mode]
        target = "" if m.startswith("decode") else ("ok" if ratio >= TARGET_RATIO else "BELOW")
        c = checks.get(m, {})
        rows.append([m, counts[m], f"{med[m]:.2f}", f"{fps[m]:.1f}", f"{ratio:.2f}", target,
                     _fmt(c.get("valid_fraction"), "{:.3f}"), _fmt(c.get("rms_px")),
                     _fmt(c.get("max_abs_offset_px")), _fmt(c.get("rms_about_mean_px"))])
        results.append({"mode": m, "frames": counts[m], "seconds_median": med[m], "seconds_all": times[m],
                        "frames_per_s": fps[m], "ratio_to_decode": ratio})
    mbit = 8 * size_mb / (n_frames / p["fps_hz"])
    print(f"\n[{case}] optivib throughput: {w}x{h} H.264 (libx264 yuv420p, preset {p['preset']}, crf {p['crf']}), "
          f"{n_frames} frames, {mbit:.1f} Mbit/s, {title}; median of {args.repeats}, {os.cpu_count()} CPUs")
    print(format_table(["mode", "frames", "seconds", "frames/s", "ratio", f"target >= {TARGET_RATIO}", "valid",
                        "RMS err px", "|offset| px", "RMS about mean px"], rows))
    print(f"ratio = frames/s divided by the faster decode-only mode ({ref_mode}); errors: tracked - true "
          f"position, all targets and axes (|offset|: largest mean error of a target and axis: the datum).")
    print("optivib track (subprocess) includes interpreter start-up and imports.")
    line = _other_line(other_cores)
    if line:
        print(line)
    for k, c in checks.items():
        for t in c["targets"]:
            if "offset_px" in t:
                print(f"sanity ({k}, {t['name']}): valid {t['valid_fraction']:.3f}, error vs ground truth: "
                      f"offset ({t['offset_px'][0]:+.4f}, {t['offset_px'][1]:+.4f}) px, RMS about mean "
                      f"({t['rms_about_mean_px'][0]:.4f}, {t['rms_about_mean_px'][1]:.4f}) px")
        for prob in c["problems"]:
            print(f"BROKEN ({k}): {prob}")
    if profile is not None:
        _print_profile(profile, {"measure_video": "measure_video (main thread only; the prefetch decoder thread "
                                                  "is not profiled, and time spent waiting for the GIL it holds "
                                                  "is charged to whatever the main thread was running)",
                                 "in_memory": f"{tracker} on frames in memory (no decoder thread)"})
    failures = [f"{case}: {k}: {prob}" for k, c in checks.items() for prob in c["problems"]]
    out = metadata("bench_throughput", args.meta())
    out.update(case=case, seeds={"scene": args.seed}, scene=p,
               video={"path": str(path), "size_mb": size_mb, "encode_s": encode_s, **stream_info},
               load_average={"start": load_start, "end": load_end}, other_processes_cpu_cores=other_cores,
               reference_mode=ref_mode, target_ratio=TARGET_RATIO, results=results,
               tracking_check=checks, profile=profile, failures=failures,
               limits={"min_valid": MIN_VALID, "max_offset_px": VIDEO_MAX_OFFSET_PX,
                       "max_rms_about_mean_px": VIDEO_MAX_SCATTER_PX})
    cli = next((r for r in results if r["mode"].startswith("optivib")), results[-1])
    summary = {"case": case, "optivib_mode": cli["mode"], "optivib_fps": cli["frames_per_s"],
               "peer": ref_mode, "peer_fps": fps[ref_mode], "ratio": cli["ratio_to_decode"],
               "goal": f">= {TARGET_RATIO}", "met": cli["ratio_to_decode"] >= TARGET_RATIO,
               "rms_optivib_px": checks.get(cli["mode"], {}).get("rms_px"), "rms_peer_px": None}
    return {"json": out, "failures": failures, "summary": summary}


def find_pyidi_python(args) -> Path | None:
    if args.no_pyidi:
        return None
    cands = [args.pyidi_python] if args.pyidi_python else []
    if os.environ.get("OPTIVIB_BENCH_PYIDI_PYTHON"):
        cands.append(Path(os.environ["OPTIVIB_BENCH_PYIDI_PYTHON"]))
    cands += [Path(sys.executable), PYIDI_DEFAULT_PYTHON]
    for c in cands:
        c = Path(c)
        if c.exists() and subprocess.run([str(c), "-c", "import pyidi"], capture_output=True).returncode == 0:
            return c
        if args.pyidi_python and c == Path(args.pyidi_python):
            raise SystemExit(f"--pyidi-python {c}: cannot import pyidi with it")
    raise SystemExit("points case: pyidi not found (tried " + ", ".join(str(c) for c in cands) + "). Install it in "
                     "its own venv: python3 -m venv /tmp/bench-venv && /tmp/bench-venv/bin/pip install pyidi==1.4.0, "
                     "then pass --pyidi-python /tmp/bench-venv/bin/python (or --no-pyidi to skip the peer)")


def run_pyidi(python: Path, npy: Path, points_yx: list, out: Path, warmup_frames: int) -> dict:
    cmd = [str(python), str(BENCH_DIR / "_pyidi_lk.py"), "--npy", str(npy), "--points-yx", json.dumps(points_yx),
           "--roi", str(POINTS_WINDOW_PX), "--warmup-frames", str(warmup_frames), "--out", str(out)]
    env = dict(os.environ)
    env.pop("PYTHONPATH", None)
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"pyidi run failed ({proc.returncode}): {proc.stderr.strip()[-2000:]}")
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    disp = np.load(out)  # (n_points, n_frames, 2) as (dy, dx), relative to frame 0
    n = disp.shape[1]
    info["series"] = [{"name": f"p{i + 1}", "frame": np.arange(n), "dxy": disp[i][:, ::-1],
                       "valid": np.all(np.isfinite(disp[i]), axis=1)} for i in range(disp.shape[0])]
    return info


def run_points_length(args, n_frames: int, pyidi_python: Path | None) -> dict:
    from optivib.io import open_video
    from optivib.config import MeasureConfig
    from optivib.measure import measure_video
    from optivib.track import track_features

    p = points_params(args, n_frames)
    path, render_s, clipped = cached_points_video(p)
    w, h = p["size_wh"]
    size_mb = path.stat().st_size / 1e6
    print(f"[points] video: {_rel(path)} ({w}x{h}, {n_frames} frames, uint8 .npy, {size_mb:.0f} MB"
          + (f", rendered in {render_s:.0f} s" if render_s is not None else ", cached") + ")", file=sys.stderr)
    truth = points_truth(p)
    bound = points_bound(p)
    pts = np.array(p["points_xy"])
    points_yx = [[int(y), int(x)] for x, y in pts]
    at = ";".join(f"{x:g},{y:g}" for x, y in pts)

    peer_mode = "pyidi LucasKanade.get_displacements"
    mem_mode = "track_features (frames in memory)"
    modes = _modes([peer_mode] if pyidi_python is not None else [], mem_mode, args)
    times: dict[str, list[float]] = {m: [] for m in modes}
    counts: dict[str, int] = {}
    checks: dict[str, dict] = {}
    pyidi_info = None

    frames_mem = None
    if not args.no_memory:
        with open_video(path, fps_hz=p["fps_hz"]) as src:
            frames_mem = list(src)

    def track_mem():
        return track_features(frames_mem, points_xy=pts, window_px=POINTS_WINDOW_PX, group=False)

    def measure(out):
        config = MeasureConfig().updated({"target": {"type": "points", "points_xy": pts.tolist()},
                                          "features": {"window_px": POINTS_WINDOW_PX},
                                          "input": {"fps_hz": p["fps_hz"]}})
        return measure_video(path, out, config).tracks

    load_start = load_average()
    other = OtherCpuLoad()
    tmp = Path(tempfile.mkdtemp(prefix="optivib-bench-"))
    profile = None
    try:
        for r in range(args.repeats):
            for m in modes:
                if m == peer_mode:
                    info = run_pyidi(pyidi_python, path, points_yx, tmp / f"pyidi{r}.npy", args.pyidi_warmup)
                    n, dt, res = info["frames"], info["seconds"], info.pop("series")
                    pyidi_info = pyidi_info or info
                    pyidi_info.setdefault("warmup_s_all", []).append(info["warmup_s"])
                elif m == mem_mode:
                    n, dt, res = _timed_series(track_mem)
                elif m.startswith("measure_video"):
                    n, dt, res = _timed_series(lambda: measure(tmp / f"measure{r}"))
                else:
                    n, dt, res = run_cli(path, tmp / f"cli{r}", ["--target", "points", "--at", at, "--fps",
                                                                 f"{p['fps_hz']:g}", "--window", str(POINTS_WINDOW_PX)])
                if m not in checks:
                    checks[m] = points_check(res, truth, len(pts), bound["rms_px"])
                counts[m] = n
                times[m].append(dt)
                print(f"  [points {n_frames}] repeat {r + 1}/{args.repeats}: {m}: {n} frames in {dt:.2f} s",
                      file=sys.stderr)
        other_cores = other.cores()
        if args.profile:
            profile = {"measure_video": profile_call(lambda: measure(tmp / "profile"))}
            if frames_mem is not None:
                profile["in_memory"] = profile_call(track_mem)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        frames_mem = None
    load_end = load_average()

    med = {m: float(np.median(times[m])) for m in modes}
    fps = {m: counts[m] / med[m] for m in modes}
    rows, results = [], []
    for m in modes:
        ratio = fps[m] / fps[peer_mode] if peer_mode in fps else None
        target = "" if m == peer_mode or ratio is None else ("ok" if ratio >= TARGET_PYIDI_RATIO else "BELOW")
        c = checks[m]
        rows.append([m, counts[m], f"{med[m]:.2f}", f"{fps[m]:.1f}", _fmt(ratio, "{:.2f}"), target,
                     f"{c['valid_fraction']:.3f}", _fmt(c["rms_px"]), _fmt(c["rms_xy_px"][0]),
                     _fmt(c["rms_xy_px"][1]), _fmt(c["rms_about_mean_px"])])
        results.append({"mode": m, "frames": counts[m], "seconds_median": med[m], "seconds_all": times[m],
                        "frames_per_s": fps[m], "ratio_to_pyidi": ratio})
    print(f"\n[points] optivib --target points against pyidi: {w}x{h} uint8 .npy, {n_frames} frames, "
          f"{len(pts)} points, {POINTS_WINDOW_PX} px windows, speckle translated by "
          f"{p['amplitude_px'][0]:g} / {p['amplitude_px'][1]:g} px sinusoids, noise {p['noise_sigma']:g}; "
          f"median of {args.repeats}, {os.cpu_count()} CPUs")
    print(format_table(["mode", "frames", "seconds", "frames/s", "x pyidi", f"target >= {TARGET_PYIDI_RATIO:g}",
                        "valid", "RMS err px", "RMS x", "RMS y", "RMS about mean"], rows))
    print(f"x pyidi = frames/s divided by pyidi's; errors: displacement (relative to frame 0) - truth, frames "
          f"1..{n_frames - 1}, all points and axes; Cramer-Rao bound of one window and frame {bound['rms_px']:.4f} px "
          f"(against one noisy reference frame ~{np.sqrt(2) * bound['rms_px']:.4f} px); failure limit "
          f"{POINTS_RMS_FACTOR * np.sqrt(2) * bound['rms_px']:.4f} px.")
    if pyidi_info is not None:
        cfg = pyidi_info["config"]
        print(f"pyidi {pyidi_info['versions']['pyidi']} (numba {pyidi_info['versions']['numba']}, "
              f"{pyidi_info['versions']['numba_num_threads']} threads, layer "
              f"{pyidi_info['versions']['numba_threading_layer']}): LucasKanade roi_size={cfg['roi_size']} "
              f"pad={cfg['pad']} max_nfev={cfg['max_nfev']} tol={cfg['tol']} int_order={cfg['int_order']} "
              f"processes={cfg['processes']} compiled kernel={cfg['compiled_kernel_used']}; get_displacements "
              f"wall time after a JIT warm-up on {pyidi_info['warmup_frames']} frames "
              f"({pyidi_info['warmup_s']:.1f} s, not counted)")
    print("optivib track (subprocess) includes interpreter start-up and imports; measure_video reads the .npy "
          "(memory-mapped) and writes the outputs.")
    if clipped:
        print(f"note: {clipped} of {n_frames * w * h} pixels clipped to 0..255 by the 8-bit quantisation")
    line = _other_line(other_cores)
    if line:
        print(line)
    for k, c in checks.items():
        for prob in c["problems"]:
            print(f"BROKEN ({k}): {prob}")
    if profile is not None:
        _print_profile(profile, {"measure_video": "measure_video --target points",
                                 "in_memory": "track_features on frames in memory"})
    failures = [f"points {n_frames}: {k}: {prob}" for k, c in checks.items() for prob in c["problems"]]
    cli = next((r for r in results if r["mode"].startswith("optivib")), results[-1])
    summary = {"case": f"points ({n_frames} frames)", "optivib_mode": cli["mode"],
               "optivib_fps": cli["frames_per_s"], "peer": peer_mode if peer_mode in fps else None,
               "peer_fps": fps.get(peer_mode), "ratio": cli["ratio_to_pyidi"], "goal": f">= {TARGET_PYIDI_RATIO:g}",
               "met": None if cli["ratio_to_pyidi"] is None else cli["ratio_to_pyidi"] >= TARGET_PYIDI_RATIO,
               "rms_optivib_px": checks[cli["mode"]]["rms_px"],
               "rms_peer_px": checks[peer_mode]["rms_px"] if peer_mode in checks else None}
    return {"result": {"n_frames": n_frames, "scene": p, "video": {"path": str(path), "size_mb": size_mb,
                                                                  "render_s": render_s, "clipped_pixels": clipped},
                       "crlb": bound, "load_average": {"start": load_start, "end": load_end},
                       "other_processes_cpu_cores": other_cores, "results": results, "tracking_check": checks,
                       "pyidi": pyidi_info, "profile": profile},
            "failures": failures, "summary": summary}


def run_points_case(args) -> dict:
    pyidi_python = find_pyidi_python(args)
    lengths = [args.frames_of("points")] + ([args.long_frames] if args.long_frames else [])
    runs = [run_points_length(args, n, pyidi_python) for n in lengths]
    out = metadata("bench_throughput", args.meta())
    out.update(case="points", seeds={"scene": args.seed},
               pyidi_python=str(pyidi_python) if pyidi_python else None, target_ratio=TARGET_PYIDI_RATIO,
               limits={"min_valid": MIN_VALID, "rms_factor_x_sqrt2_crlb": POINTS_RMS_FACTOR},
               runs=[r["result"] for r in runs], failures=[f for r in runs for f in r["failures"]])
    return {"json": out, "failures": out["failures"], "summaries": [r["summary"] for r in runs]}


# ---------------------------------------------------------------------------

def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, e.g. 1920x1080, got {text!r}") from None
    if w < 200 or h < 200 or w % 2 or h % 2:
        raise argparse.ArgumentTypeError("WxH: both even and >= 200 (yuv420p)")
    return (w, h)


def json_path(case: str, args) -> Path:
    if args.json is not None:
        return args.json
    # the 24 px checkerboard keeps the file name it had before the other cases existed
    return BENCH_DIR / ("bench_throughput.json" if case == "checkerboard24" else f"bench_throughput_{case}.json")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--case", choices=[*CASES, "all"], default=None, action="append",
                    help="which case(s) to run (repeatable; default all)")
    ap.add_argument("--frames", type=int, default=None,
                    help="frames in the video (default: 800 for points, 600 for the others)")
    ap.add_argument("--long-frames", type=int, default=0, metavar="N",
                    help="points: also run a second, longer stack of N frames (e.g. 8000), so start-up amortises")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats of each mode; median reported (default 3)")
    ap.add_argument("--size", type=parse_size, default=(1920, 1080), metavar="WxH",
                    help="frame size of the video cases (default 1920x1080)")
    ap.add_argument("--crf", type=int, default=18, help="libx264 constant rate factor (default 18)")
    ap.add_argument("--preset", default="medium", help="libx264 preset (default medium, libx264's own default)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the textures and noise (default 0)")
    ap.add_argument("--pyidi-python", type=Path, default=None, metavar="PYTHON",
                    help="interpreter of the venv that holds pyidi (default: $OPTIVIB_BENCH_PYIDI_PYTHON, this "
                         f"interpreter if it can import pyidi, else {PYIDI_DEFAULT_PYTHON})")
    ap.add_argument("--pyidi-warmup", type=int, default=5, metavar="N",
                    help="frames of pyidi's untimed JIT warm-up run (default 5)")
    ap.add_argument("--no-pyidi", action="store_true", help="points: skip the pyidi peer (no ratio)")
    ap.add_argument("--no-cli", action="store_true", help="skip the subprocess run of the command line")
    ap.add_argument("--no-memory", action="store_true",
                    help="skip the in-memory tracking run (needs frames x w x h bytes of RAM)")
    ap.add_argument("--profile", action="store_true",
                    help="add one cProfile run of measure_video (and of the in-memory tracker); print the top 15 functions")
    ap.add_argument("--json", type=Path, default=None,
                    help="output JSON (one case only; default benchmarks/bench_throughput.json for checkerboard24, "
                         "benchmarks/bench_throughput_<case>.json for the others)")
    args = ap.parse_args(argv)
    cases = list(CASES) if not args.case or "all" in args.case else list(dict.fromkeys(args.case))
    if args.json is not None and len(cases) != 1:
        ap.error("--json needs a single --case")
    if args.frames is not None and args.frames < 30:
        ap.error("--frames: at least 30")
    argv_meta = {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(args).items()}
    argv_meta["case"] = cases
    args.meta = lambda: argv_meta
    args.frames_of = lambda kind: args.frames if args.frames is not None else DEFAULT_FRAMES[
        "points" if kind == "points" else "checkerboard24"]

    failures, summaries = [], []
    for case in cases:
        res = run_points_case(args) if case == "points" else run_video_case(case, args)
        path = json_path(case, args)
        res["json"]["status"] = "FAILED" if res["failures"] else "ok"
        write_json(path, res["json"])
        print(f"wrote {path}", file=sys.stderr)
        failures += res["failures"]
        summaries += res.get("summaries", [res.get("summary")])
        print()
    if len(summaries) > 1:
        rows = [[s["case"], s["optivib_mode"].split(" (")[0], _fmt(s["optivib_fps"], "{:.1f}"), s["peer"] or "",
                 _fmt(s["peer_fps"], "{:.1f}"), _fmt(s["ratio"], "{:.2f}"), s["goal"],
                 "" if s["met"] is None else ("met" if s["met"] else "MISSED"),
                 _fmt(s["rms_optivib_px"]), _fmt(s["rms_peer_px"])] for s in summaries]
        print("summary (optivib: the command line where it ran):")
        print(format_table(["case", "optivib", "frames/s", "peer / floor", "frames/s", "ratio", "goal", "",
                            "RMS err px", "peer RMS px"], rows))
    if failures:
        for f in failures:
            print(f"FAILED: {f}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
