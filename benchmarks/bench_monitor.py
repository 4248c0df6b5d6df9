"""Latency and dropped frames of ``optivib monitor`` on a live 640x480, 60 frames/s stream of one checkerboard.

The recording (a 4x4-square checkerboard of 20 px squares on a light background, sub-pixel sinusoidal
motion, noise sigma 2, :mod:`optivib.synth`) is sent as a camera would, paced at 60 frames/s:

* ``udp``: H.264 (crf 16, GOP 10) in MPEG-TS over UDP on 127.0.0.1, from a separate sender process
  (``tests/monitor/_sender.py``), received by ``optivib monitor udp://...`` in another process;
* ``replay``: the same frames as a lossless file, ``optivib monitor FILE --realtime``.

* ``kill -9``: the replay killed (SIGKILL) half-way, then the same command with ``--resume``: rows
  before the kill and after the resume, duplicates, missing frames, and the largest difference from
  the uninterrupted replay.

For each, from the store: frames stored, frames dropped (the tracker fell behind the queue), the
processing latency (a frame's arrival to the commit that makes its row readable) as percentiles of
the frames after the reference (``runs.latency_*``), and the error of the stored displacement
against the truth.  Goal (issue 12): no frame dropped, latency <= 1 s.

Run::

    .venv/bin/python benchmarks/bench_monitor.py [--seconds 30] [--json benchmarks/bench_monitor.json]
"""

from __future__ import annotations

import argparse
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import BENCH_DIR, format_table, load_average, metadata, write_json  # noqa: E402

ROOT = BENCH_DIR.parent
FPS = 60.0


def render(seconds: float, d: Path):
    from optivib.synth import CheckerboardTarget, Scene, sinusoid, write_video

    sc = Scene((480, 640), (CheckerboardTarget((320.3, 240.2), square_px=20.0,
                                               trajectory=sinusoid((0.8, 0.5), (2.0, 3.1))),),
               n_frames=int(round(seconds * FPS)), fps_hz=FPS, noise_sigma=2.0, blur_sigma_px=0.8, seed=5)
    frames = np.stack([np.asarray(f.image) for f in sc.frames()]).astype(np.uint8)
    np.save(d / "frames.npy", frames)
    video = write_video(sc, d / "clip.mkv", codec="ffv1", pix_fmt="gray")
    return sc, Path(video)


def monitor_cmd(source: str, store: Path, extra: list[str]) -> list[str]:
    return [sys.executable, "-m", "optivib.cli.main", "-q", "monitor", source, "--board", "3x3", "--store",
            str(store), *extra]


def result(store: Path, truth: np.ndarray) -> dict:
    db = sqlite3.connect(store)
    run = db.execute("SELECT frames, dropped_frames, latency_p50_s, latency_p95_s, latency_p99_s, latency_max_s, "
                     "stop_reason FROM runs").fetchone()
    s = np.array(db.execute("SELECT frame, dx_px, dy_px, valid FROM samples ORDER BY frame").fetchall(), float)
    db.close()
    n = s.shape[0]
    k = min(range(0, truth.shape[0] - n + 1), key=lambda k: np.nanmean((s[:, 1] - truth[k:k + n, 0]) ** 2))
    err = s[:, 1:3] - truth[k:k + n]
    err -= np.nanmean(err, axis=0)
    return {"frames_stored": int(run[0]), "dropped_frames": int(run[1]), "latency_p50_s": run[2],
            "latency_p95_s": run[3], "latency_p99_s": run[4], "latency_max_s": run[5], "stop_reason": run[6],
            "valid_fraction": float(s[:, 3].mean()) if n else 0.0,
            "rms_error_px": float(np.sqrt(np.nanmean(err ** 2))) if n else None}


def run_udp(d: Path, truth, seconds: float) -> dict:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    store = d / "udp.sqlite"
    mon = subprocess.Popen(monitor_cmd(f"udp://127.0.0.1:{port}", store, ["--idle-stop", "3"]),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(2.0)  # listening before the camera starts
    sender = subprocess.run([sys.executable, str(ROOT / "tests" / "monitor" / "_sender.py"), str(d / "frames.npy"),
                             f"udp://127.0.0.1:{port}?pkt_size=1316", "--fps", str(FPS)],
                            capture_output=True, text=True, timeout=seconds + 60)
    out, err = mon.communicate(timeout=60)
    if sender.returncode or mon.returncode:
        raise SystemExit(f"udp run failed: sender {sender.returncode} {sender.stderr[-300:]} / monitor "
                         f"{mon.returncode} {err[-300:]}")
    return {"mode": "udp MPEG-TS H.264, separate sender", **result(store, truth), "sent": int(truth.shape[0])}


def run_replay(d: Path, video: Path, truth) -> dict:
    store = d / "replay.sqlite"
    r = subprocess.run(monitor_cmd(str(video), store, ["--realtime"]), capture_output=True, text=True, timeout=600)
    if r.returncode:
        raise SystemExit(f"replay run failed: {r.stderr[-300:]}")
    return {"mode": "file replayed --realtime (ffv1)", **result(store, truth), "sent": int(truth.shape[0])}


def run_kill_resume(d: Path, video: Path, truth, seconds: float) -> dict:
    import os
    import signal

    store = d / "kill.sqlite"
    cmd = monitor_cmd(str(video), store, [])
    proc = subprocess.Popen(cmd + ["--realtime"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    time.sleep(2.0 + seconds / 2)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    db = sqlite3.connect(store)
    before = db.execute("SELECT COUNT(*) FROM samples").fetchone()[0]
    db.close()
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=600)
    if r.returncode:
        raise SystemExit(f"resume failed: {r.stderr[-300:]}")
    db = sqlite3.connect(store)
    rows, distinct = db.execute("SELECT COUNT(*), COUNT(DISTINCT frame) FROM samples").fetchone()
    frames = np.array([f for (f,) in db.execute("SELECT frame FROM samples ORDER BY frame")])
    ours = np.array(db.execute("SELECT dx_px, dy_px FROM samples ORDER BY frame").fetchall(), float)
    db.close()
    ref = sqlite3.connect(d / "replay.sqlite")
    theirs = np.array(ref.execute("SELECT dx_px, dy_px FROM samples ORDER BY frame").fetchall(), float)
    ref.close()
    missing = int(truth.shape[0] - np.unique(frames).size)
    return {"mode": "kill -9 half-way, then --resume", "rows_before_kill": int(before), "rows_after_resume": int(rows),
            "duplicates": int(rows - distinct), "missing_frames": missing,
            "max_diff_from_uninterrupted_px": float(np.nanmax(np.abs(ours - theirs))) if ours.shape == theirs.shape
            else None}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="length of the stream, s (default 30)")
    ap.add_argument("--json", type=Path, default=BENCH_DIR / "bench_monitor.json")
    args = ap.parse_args()
    load0 = load_average()
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        sc, video = render(args.seconds, d)
        truth = sc.target_xy_px(0)
        truth = truth - truth[0]
        rows = [run_udp(d, truth, args.seconds), run_replay(d, video, truth)]
        kill = run_kill_resume(d, video, truth, args.seconds)
    ms = lambda v: "-" if v is None else f"{1e3 * v:.0f}"  # noqa: E731
    print(f"\noptivib monitor: 640x480 at {FPS:g} frames/s, one 4x4 checkerboard (20 px squares), "
          f"{args.seconds:g} s; latency = arrival to commit (readable in the store), frames after the reference")
    print(format_table(["mode", "sent", "stored", "dropped", "valid", "p50 ms", "p95 ms", "p99 ms", "max ms",
                        "RMS err px", "goal"],
                       [[r["mode"], r["sent"], r["frames_stored"], r["dropped_frames"], f"{r['valid_fraction']:.3f}",
                         ms(r["latency_p50_s"]), ms(r["latency_p95_s"]), ms(r["latency_p99_s"]),
                         ms(r["latency_max_s"]), f"{r['rms_error_px']:.4f}",
                         "ok" if r["dropped_frames"] == 0 and (r["latency_max_s"] or 9) <= 1.0 else "MISSED"]
                        for r in rows]))
    print("udp: frames before the first key frame the receiver sees (GOP 10) are not decodable; stored = sent "
          "minus those")
    print("\n" + format_table(["mode", "rows before kill", "rows after resume", "duplicates", "missing frames",
                               "max |diff| px vs uninterrupted"],
                              [[kill["mode"], kill["rows_before_kill"], kill["rows_after_resume"], kill["duplicates"],
                                kill["missing_frames"], f"{kill['max_diff_from_uninterrupted_px']:.2e}"]]))
    out = metadata("bench_monitor", vars(args))
    out.update(load_average={"start": load0, "end": load_average()}, results=rows, kill_resume=kill)
    write_json(args.json, out)
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
