"""Scale-out on Dask: one long 1080p H.264 recording and a 20-recording campaign, serial and on a local
cluster of 1 and 2 workers, whole commands.

* ``video``: ``optivib track`` on the throughput benchmark's 1080p checkerboard scene
  (:func:`bench_throughput.build_scene`, 24 px squares, crf 18, preset medium: a key frame every 250
  frames), 3000 frames; serially and with ``--workers 1`` / ``--workers 2``.  The chunked runs'
  ``points.csv`` and ``targets.csv`` must be byte-identical to the serial run's (else exit 1).
* ``batch``: ``optivib batch`` of 20 recordings (640x480, 300 frames each, H.264 crf 18; the same
  kind of scene with other seeds and motions); serially and with ``--workers 1`` / ``--workers 2``.
  Every run's summary must hold the serial run's rows (elapsed times aside).

Each command runs in a subprocess; the peak resident memory of the command and of each Dask worker
process is sampled every 0.1 s (psutil, whole process tree).  Speed-up is the serial wall time over
the run's.  Goal (issue 15): >= 1.7 x with 2 workers for the video.

Run::

    python benchmarks/bench_scaleout.py [--case all|video|batch] [--frames 3000] [--recordings 20]
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from types import SimpleNamespace

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import BENCH_DIR, CACHE_DIR, OtherCpuLoad, format_table, metadata, param_hash, write_json  # noqa: E402
from bench_throughput import build_scene, cached_video, optivib_command, scene_params  # noqa: E402

GOAL_SPEEDUP = 1.7
MODES = (("serial", []), ("1 worker", ["--workers", "1"]), ("2 workers", ["--workers", "2"]))


def _tree_peaks(proc, stop: threading.Event, peaks: dict) -> None:
    """Sample the resident memory of ``proc`` and its descendants: ``peaks[pid] = (role, max RSS bytes)``."""
    import psutil

    root = psutil.Process(proc.pid)
    while not stop.is_set():
        try:
            procs = [root, *root.children(recursive=True)]
        except psutil.Error:
            break
        for p in procs:
            try:
                rss = p.memory_info().rss
                cmd = " ".join(p.cmdline())
            except psutil.Error:
                continue
            # Dask's worker processes are multiprocessing spawns; its resource tracker is not a worker
            role = ("command" if p.pid == proc.pid else
                    "worker" if "spawn_main" in cmd and "resource_tracker" not in cmd else "other")
            old = peaks.get(p.pid, (role, 0))
            peaks[p.pid] = (role, max(old[1], rss))
        stop.wait(0.1)


def run(cmd: list[str]) -> dict:
    stop = threading.Event()
    peaks: dict = {}
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    th = threading.Thread(target=_tree_peaks, args=(proc, stop, peaks), daemon=True)
    th.start()
    out, err = proc.communicate()
    elapsed = time.perf_counter() - t0
    stop.set()
    th.join()
    if proc.returncode not in (0,):
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {err.strip()[-2000:]}")
    workers = [v for r, v in peaks.values() if r == "worker"]
    return {"elapsed_s": elapsed, "command_peak_rss_mb": max((v for r, v in peaks.values() if r == "command"),
                                                             default=0) / 2 ** 20,
            "worker_peak_rss_mb": [w / 2 ** 20 for w in sorted(workers, reverse=True)],
            "stdout": out.strip().splitlines()[-3:]}


def video_case(args, tmp: Path) -> dict:
    sargs = SimpleNamespace(size=(1920, 1080), frames_of=lambda _: args.frames, seed=0, crf=18, preset="medium")
    p = scene_params(sargs)
    path, encode_s = cached_video(build_scene(p), p, prefix="scaleout")
    rows, files = [], {}
    for mode, extra in MODES:
        out = tmp / f"video_{mode.replace(' ', '_')}"
        r = run(optivib_command() + ["-q", "track", str(path), "--board", "3x3", *extra, "-o", str(out)])
        info = json.loads((out / "run.json").read_text())
        r.update(mode=mode, frames=info["frames"]["tracked"], parallel=info["parallel"])
        files[mode] = {f: (out / f).read_bytes() for f in ("points.csv", "targets.csv")}
        r["identical_to_serial"] = files[mode] == files["serial"]
        rows.append(r)
    for r in rows:
        r["speedup"] = rows[0]["elapsed_s"] / r["elapsed_s"]
    return {"video": str(path), "encode_s": encode_s, "params": p, "runs": rows}


def batch_case(args, tmp: Path) -> dict:
    videos = []
    for i in range(args.recordings):
        sargs = SimpleNamespace(size=(640, 480), frames_of=lambda _: 300, seed=100 + i, crf=18, preset="medium")
        p = scene_params(sargs)
        p.update(amplitude_px=[1.0 + 0.1 * i, 0.5 + 0.05 * i], f_hz=[2.0 + 0.2 * i, 3.1 + 0.15 * i])
        videos.append(cached_video(build_scene(p), p, prefix="scaleout_batch")[0])
    manifest = tmp / "campaign.yaml"
    manifest.write_text("defaults:\n  track: {target: {board: 3x3}}\nrecordings:\n"
                        + "".join(f"  - video: {v}\n    name: rec{i:02d}\n" for i, v in enumerate(videos)))
    rows, summaries = [], {}
    for mode, extra in MODES:
        out = tmp / f"batch_{mode.replace(' ', '_')}"
        r = run(optivib_command() + ["-q", "batch", str(manifest), *extra, "-o", str(out)])
        with open(out / "summary.csv", newline="") as f:
            summaries[mode] = [{k: v for k, v in row.items() if k != "elapsed_s"} for row in csv.DictReader(f)]
        r.update(mode=mode, recordings=len(summaries[mode]),
                 frames=sum(int(row["frames"] or 0) for row in summaries[mode]),
                 identical_to_serial=summaries[mode] == summaries["serial"])
        rows.append(r)
    for r in rows:
        r["speedup"] = rows[0]["elapsed_s"] / r["elapsed_s"]
    return {"recordings": len(videos), "params_hash": param_hash({"n": len(videos)}), "runs": rows}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--case", choices=("all", "video", "batch"), default="all")
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--recordings", type=int, default=20)
    ap.add_argument("--out", type=Path, default=BENCH_DIR / "bench_scaleout.json")
    args = ap.parse_args()
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    result = {"meta": metadata("bench_scaleout", vars(args)), "goal_speedup_2_workers": GOAL_SPEEDUP}
    ok = True
    load = OtherCpuLoad()
    with tempfile.TemporaryDirectory(prefix="optivib-scaleout-") as d:
        tmp = Path(d)
        for case in (("video", "batch") if args.case == "all" else (args.case,)):
            res = video_case(args, tmp) if case == "video" else batch_case(args, tmp)
            result[case] = res
            unit = "frames"
            print(f"\n{case}: " + (f"{res['runs'][0]['frames']} frames of 1920x1080 H.264" if case == "video"
                                  else f"{res['recordings']} recordings of 300 frames, 640x480 H.264"))
            print(format_table(
                ["mode", unit, "wall s", "frames/s", "speed-up", "command MB", "workers MB", "same as serial"],
                [[r["mode"], r["frames"], f"{r['elapsed_s']:.1f}", f"{r['frames'] / r['elapsed_s']:.1f}",
                  f"{r['speedup']:.2f}", f"{r['command_peak_rss_mb']:.0f}",
                  " / ".join(f"{w:.0f}" for w in r["worker_peak_rss_mb"]) or "-",
                  "yes" if r["identical_to_serial"] else "NO"] for r in res["runs"]]))
            ok &= all(r["identical_to_serial"] for r in res["runs"])
            if case == "video":
                for r in res["runs"][1:]:
                    print(f"  {r['mode']}: {r['parallel']['mode']}, {len(r['parallel'].get('chunks', []))} chunks, "
                          f"repaired {r['parallel'].get('repaired')}")
    result["other_cpu_load_cores"] = load.cores()
    print(f"other processes used {result['other_cpu_load_cores'] or 0:.2f} cores meanwhile")
    write_json(args.out, result)
    print(f"\nwrote {args.out}")
    if not ok:
        print("FAILED: a parallel run differs from the serial run", file=sys.stderr)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
