"""Throughput of ``optivib track`` on a 1080p H.264 video, against decoding alone.

Renders (once, cached in ``benchmarks/.cache/``) a synthetic recording: a
4x4-square checkerboard marker (24 px squares) moving by a few pixels on a
static textured background, noise sigma 2 grey levels, encoded with libx264
(yuv420p, preset "medium" - libx264's own default, not write_video's
"ultrafast" - crf 18) through :func:`optivib.synth.write_video`.  It then times,
in the same run and interleaved, ``--repeats`` times each:

* ``decode``: iterating :func:`optivib.io.open_video` and touching each
  frame's image, with ``prefetch=0`` and ``prefetch=4``;
* ``track (in memory)``: :func:`optivib.track.track_checkerboard` on frames
  already decoded into memory (the tracker's own cost, no decoding);
* ``measure_video``: the library call behind ``optivib track``, end to end
  (open, decode with ``prefetch=4``, track, write the outputs);
* ``optivib track``: the command line itself in a subprocess (includes the
  interpreter start-up and imports).

Reports the median over repeats and the ratio to the faster of the two
decode-only runs (target: >= 0.9, i.e. tracking costs at most 10 % of the
decoding throughput).  ``--profile`` adds one cProfile run of
``measure_video`` (not timed) and prints the top functions by cumulative time.

Run::

    /tmp/venv/bin/python benchmarks/bench_throughput.py [--frames 600] [--repeats 3] [--size 1920x1080]
"""

from __future__ import annotations

import argparse
import cProfile
import io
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

TARGET_RATIO = 0.9


# ---------------------------------------------------------------------------
# the recording
# ---------------------------------------------------------------------------

def scene_params(args) -> dict:
    w, h = args.size
    return dict(size_wh=[w, h], n_frames=args.frames, fps_hz=60.0, square_px=24.0, squares=[4, 4],
                amplitude_px=[2.0, 1.2], f_hz=[3.0, 4.7], phase_rad=[0.0, 0.5], noise_sigma=2.0,
                blur_sigma_px=0.7, n_background_rects=int(round(400 * w * h / (1920 * 1080))),
                seed=args.seed, codec="libx264", crf=args.crf, preset=args.preset, pix_fmt="yuv420p",
                renderer=2)  # 2: target plates occlude the background texture


def build_scene(p: dict):
    """The synthetic recording described by ``p`` (see :func:`scene_params`)."""
    from optivib.synth import CheckerboardTarget, Rectangle, Scene, sinusoid

    w, h = p["size_wh"]
    rng = np.random.default_rng([p["seed"], 1])
    sq = p["square_px"]
    center = (0.37 * w + 0.3, 0.55 * h + 0.45)
    # board (4 squares) + quiet zone (1 square each side) + motion margin: keep the texture out of it
    half = (p["squares"][0] / 2 + 1) * sq + max(p["amplitude_px"]) + 8
    rects = []
    while len(rects) < p["n_background_rects"]:
        rw, rh = rng.uniform(4, 120, 2)
        x0, y0 = rng.uniform(-rw, w), rng.uniform(-rh, h)
        if (x0 < center[0] + half and x0 + rw > center[0] - half
                and y0 < center[1] + half and y0 + rh > center[1] - half):
            continue
        rects.append(Rectangle(x0, y0, x0 + rw, y0 + rh, float(rng.uniform(-30, 30))))
    target = CheckerboardTarget(center_xy_px=center, squares=tuple(p["squares"]), square_px=sq,
                                trajectory=sinusoid(p["amplitude_px"], p["f_hz"], p["phase_rad"]))
    return Scene(image_shape=(h, w), targets=(target,), n_frames=p["n_frames"], fps_hz=p["fps_hz"],
                 background_rects=tuple(rects), blur_sigma_px=p["blur_sigma_px"], noise_sigma=p["noise_sigma"],
                 bit_depth=8, seed=p["seed"])


def cached_video(scene, p: dict) -> tuple[Path, float | None]:
    """Path of the encoded recording (rendered and encoded if not cached) and the encode time (None if cached)."""
    from optivib.synth import write_video

    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    path = CACHE_DIR / f"throughput_{param_hash(p)}.mp4"
    if path.exists():
        return path, None
    tmp = path.with_name(path.stem + ".partial.mp4")
    t0 = time.perf_counter()
    write_video(scene, tmp, codec=p["codec"], crf=p["crf"], preset=p["preset"], pix_fmt=p["pix_fmt"])
    elapsed = time.perf_counter() - t0
    os.replace(tmp, path)
    return path, elapsed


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


def run_track_in_memory(frames: list) -> tuple[int, float, object]:
    from optivib.track import track_checkerboard

    t0 = time.perf_counter()
    tracks = track_checkerboard(frames, (3, 3))
    return tracks.n_frames, time.perf_counter() - t0, tracks


def run_measure(path: Path, outdir: Path) -> tuple[int, float, object]:
    from optivib.measure import measure_video

    t0 = time.perf_counter()
    res = measure_video(path, outdir, board_size=(3, 3), mm_per_px=1.0)
    return res.tracks[0].n_frames, time.perf_counter() - t0, res.tracks[0]


def optivib_command() -> list[str]:
    exe = Path(sys.executable).parent / "optivib"
    if exe.exists():
        return [str(exe)]
    found = shutil.which("optivib")
    if found:
        return [found]
    return [sys.executable, "-c", "import sys; from optivib.cli.main import main; sys.exit(main())"]


def run_cli(path: Path, outdir: Path) -> tuple[int, float]:
    import json

    cmd = optivib_command() + ["-q", "track", str(path), "--board", "3x3", "--scale", "1", "-o", str(outdir)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    elapsed = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()}")
    n = json.loads((outdir / "run.json").read_text())["frames"]["tracked"]
    return n, elapsed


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


def profile_measure(path: Path, outdir: Path, top: int = 15) -> dict:
    """One cProfile run of measure_video (main thread only: the prefetch decoder thread is not seen)."""
    from optivib.measure import measure_video

    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    measure_video(path, outdir, board_size=(3, 3), mm_per_px=1.0)
    prof.disable()
    return {"wall_s": time.perf_counter() - t0, **_profile_rows(prof, top)}


def profile_in_memory(frames: list, top: int = 15) -> dict:
    """One cProfile run of track_checkerboard on frames in memory (no decoder thread competing)."""
    from optivib.track import track_checkerboard

    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    track_checkerboard(frames, (3, 3))
    prof.disable()
    return {"wall_s": time.perf_counter() - t0, **_profile_rows(prof, top)}


def tracking_check(tracks, scene) -> dict:
    """Valid fraction and error of the tracked positions against the ground truth (sanity check)."""
    truth = scene.target_xy_px()[: tracks.n_frames]
    err = tracks.target_xy_px - truth
    v = tracks.target_valid
    e = err[v]
    return {"valid_fraction": float(v.mean()),
            "offset_px": e.mean(axis=0) if e.size else [np.nan, np.nan],
            "rms_about_mean_px": e.std(axis=0) if e.size else [np.nan, np.nan],
            "median_sigma_px": float(np.nanmedian(tracks.target_sigma_px)) if v.any() else np.nan}


# ---------------------------------------------------------------------------

def parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxH, e.g. 1920x1080, got {text!r}") from None
    if w < 200 or h < 200 or w % 2 or h % 2:
        raise argparse.ArgumentTypeError("WxH: both even and >= 200 (yuv420p)")
    return (w, h)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=600, help="frames in the video (default 600)")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats of each mode; median reported (default 3)")
    ap.add_argument("--size", type=parse_size, default=(1920, 1080), metavar="WxH", help="frame size (default 1920x1080)")
    ap.add_argument("--crf", type=int, default=18, help="libx264 constant rate factor (default 18)")
    ap.add_argument("--preset", default="medium", help="libx264 preset (default medium, libx264's own default)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the background texture and noise (default 0)")
    ap.add_argument("--no-cli", action="store_true", help="skip the subprocess run of the command line")
    ap.add_argument("--no-memory", action="store_true", help="skip the in-memory tracking run (needs frames x w x h bytes of RAM)")
    ap.add_argument("--profile", action="store_true", help="add one cProfile run of measure_video (and of the in-memory tracker); print the top 15 functions")
    ap.add_argument("--json", type=Path, default=BENCH_DIR / "bench_throughput.json", help="output JSON")
    args = ap.parse_args(argv)

    p = scene_params(args)
    scene = build_scene(p)
    path, encode_s = cached_video(scene, p)
    size_mb = path.stat().st_size / 1e6
    print(f"video: {path.relative_to(BENCH_DIR.parent) if path.is_relative_to(BENCH_DIR.parent) else path} "
          f"({args.size[0]}x{args.size[1]}, {args.frames} frames, libx264 {args.preset} crf {args.crf}, {size_mb:.1f} MB"
          + (f", rendered+encoded in {encode_s:.0f} s" if encode_s is not None else ", cached") + ")",
          file=sys.stderr)
    try:
        import av
        with av.open(str(path)) as c:
            s = c.streams.video[0]
            stream_info = {"codec": s.codec_context.name, "pix_fmt": s.codec_context.pix_fmt,
                           "profile": s.codec_context.profile, "bit_rate": c.bit_rate,
                           "frames_declared": s.frames}
    except Exception as exc:  # noqa: BLE001 - informative only
        stream_info = {"error": str(exc)}

    modes = ["decode, prefetch=0", "decode, prefetch=4"]
    if not args.no_memory:
        modes.append("track_checkerboard (frames in memory)")
    modes.append("measure_video (= optivib track)")
    if not args.no_cli:
        modes.append("optivib -q track (subprocess)")
    times: dict[str, list[float]] = {m: [] for m in modes}
    counts: dict[str, int] = {}
    checks = {}

    frames_mem = None
    if not args.no_memory:
        from optivib.io import open_video

        with open_video(path) as src:
            frames_mem = list(src)

    load_start = load_average()
    other = OtherCpuLoad()
    tmp = Path(tempfile.mkdtemp(prefix="optivib-bench-"))
    try:
        for r in range(args.repeats):  # interleaved, so slow drifts of the machine hit every mode alike
            for m in modes:
                if m.startswith("decode"):
                    n, dt = run_decode(path, 0 if "=0" in m else 4)
                elif m.startswith("track_checkerboard"):
                    n, dt, tracks = run_track_in_memory(frames_mem)
                    checks.setdefault("track_checkerboard", tracking_check(tracks, scene))
                elif m.startswith("measure_video"):
                    n, dt, tracks = run_measure(path, tmp / f"measure{r}")
                    checks.setdefault("measure_video", tracking_check(tracks, scene))
                else:
                    n, dt = run_cli(path, tmp / f"cli{r}")
                counts[m] = n
                times[m].append(dt)
                print(f"  repeat {r + 1}/{args.repeats}: {m}: {n} frames in {dt:.2f} s", file=sys.stderr)
        profile = None
        if args.profile:
            profile = {"measure_video": profile_measure(path, tmp / "profile")}
            if frames_mem is not None:
                profile["track_checkerboard_in_memory"] = profile_in_memory(frames_mem)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        frames_mem = None

    load_end = load_average()
    other_cores = other.cores()
    med = {m: float(np.median(times[m])) for m in modes}
    fps = {m: counts[m] / med[m] for m in modes}
    ref_mode = max(modes[:2], key=lambda m: fps[m])
    rows = []
    results = []
    for m in modes:
        ratio = fps[m] / fps[ref_mode]
        target = "" if m.startswith("decode") else ("ok" if ratio >= TARGET_RATIO else "BELOW")
        rows.append([m, counts[m], f"{med[m]:.2f}", f"{fps[m]:.1f}", f"{ratio:.2f}", target])
        results.append({"mode": m, "frames": counts[m], "seconds_median": med[m], "seconds_all": times[m],
                        "frames_per_s": fps[m], "ratio_to_decode": ratio})
    w, h = args.size
    print(f"\noptivib throughput: {w}x{h} H.264 (libx264 yuv420p, preset {args.preset}, crf {args.crf}), "
          f"{args.frames} frames, {8 * size_mb / (args.frames / p['fps_hz']):.1f} Mbit/s, "
          f"median of {args.repeats}, {os.cpu_count()} CPUs")
    print(format_table(["mode", "frames", "seconds", "frames/s", "ratio", f"target >= {TARGET_RATIO}"], rows))
    print(f"ratio = frames/s divided by the faster decode-only mode ({ref_mode}).")
    print("optivib track (subprocess) includes interpreter start-up and imports.")
    if other_cores is not None:
        print(f"other processes used {other_cores:.2f} of the {os.cpu_count()} CPUs during the timed runs"
              + (" - the machine was shared: timings are pessimistic and noisy" if other_cores > 0.2 else ""))
    for k, c in checks.items():
        print(f"sanity ({k}): valid {c['valid_fraction']:.3f}, error vs ground truth: "
              f"offset ({c['offset_px'][0]:+.4f}, {c['offset_px'][1]:+.4f}) px, "
              f"RMS about mean ({c['rms_about_mean_px'][0]:.4f}, {c['rms_about_mean_px'][1]:.4f}) px, "
              f"median reported sigma {c['median_sigma_px']:.4f} px")
    if profile is not None:
        titles = {"measure_video": "measure_video (main thread only; the prefetch decoder thread is not "
                                   "profiled, and time spent waiting for the GIL it holds is charged to "
                                   "whatever the main thread was running)",
                  "track_checkerboard_in_memory": "track_checkerboard on frames in memory (no decoder thread)"}
        for key, prof in profile.items():
            print(f"\ncProfile of {titles[key]}; one run, {prof['wall_s']:.1f} s wall under the profiler; "
                  "top 15 by cumulative time:")
            prow = [[r["function"], r["ncalls"], f"{r['tottime_s']:.2f}", f"{r['cumtime_s']:.2f}"]
                    for r in prof["top_cumulative"]]
            print(format_table(["function", "ncalls", "tottime s", "cumtime s"], prow, align="lrrr"))

    out = metadata("bench_throughput", {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(args).items()})
    out.update(seeds={"scene": args.seed}, scene=p, video={"path": str(path), "size_mb": size_mb,
                                                           "encode_s": encode_s, **stream_info},
               load_average={"start": load_start, "end": load_end}, other_processes_cpu_cores=other_cores,
               reference_mode=ref_mode, target_ratio=TARGET_RATIO, results=results, tracking_check=checks,
               profile=profile)
    write_json(args.json, out)
    print(f"\nwrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
