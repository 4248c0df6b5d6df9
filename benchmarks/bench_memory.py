"""Peak memory of ``optivib track`` against the length of the video: it must not grow with it.

Renders one 640x480 H.264 recording per length (a 4x4-square checkerboard
marker vibrating by a sub-pixel sinusoid), then runs
:func:`optivib.measure.measure_video` on each in a fresh subprocess and reads
its peak resident set size (``ru_maxrss``).  What may grow is only the
per-frame result table (points, targets: about 1.5 kB per frame); frames are
streamed.

    python benchmarks/bench_memory.py [--frames 500 2000 5000]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import BENCH_DIR, format_table, metadata, write_json

CHILD = r"""
import json, resource, sys, tempfile
from optivib.synth import Scene, CheckerboardTarget, sinusoid, write_video
from optivib.config import MeasureConfig, ScaleConfig, TargetConfig
from optivib.measure import measure_video
n = int(sys.argv[1]); d = sys.argv[2]
sc = Scene((480, 640), (CheckerboardTarget((320.3, 240.7), square_px=24.0,
                                           trajectory=sinusoid((0.5, 0.4), (2.0, 3.1))),),
           n_frames=n, fps_hz=100.0, seed=0)
p = write_video(sc, d + "/v.mp4", crf=18, preset="ultrafast")
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
res = measure_video(str(p), d + "/out", MeasureConfig(target=TargetConfig(board=(3, 3)),
                                                      scale=ScaleConfig(mm_per_px=1.0)))
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"frames": res.tracks[0].n_frames, "rss_before_mb": before / 1024, "rss_peak_mb": after / 1024,
                  "valid": float(res.tracks[0].target_valid.mean())}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, nargs="+", default=[500, 2000, 5000], help="video lengths")
    ap.add_argument("--json", type=Path, default=BENCH_DIR / "bench_memory.json", help="output JSON")
    args = ap.parse_args()
    rows, results = [], []
    for n in args.frames:
        with tempfile.TemporaryDirectory() as d:
            out = subprocess.run([sys.executable, "-c", CHILD, str(n), d], capture_output=True, text=True,
                                 check=True).stdout.strip().splitlines()[-1]
        r = json.loads(out)
        results.append(r)
        rows.append([r["frames"], f"{r['rss_before_mb']:.0f}", f"{r['rss_peak_mb']:.0f}",
                     f"{r['rss_peak_mb'] - r['rss_before_mb']:.0f}", f"{r['valid']:.3f}"])
        print(f"  {n} frames done", file=sys.stderr)
    print("optivib track peak memory (640x480 H.264, fresh process per length)")
    print(format_table(["frames", "RSS before MB", "peak RSS MB", "tracking adds MB", "valid"], rows))
    write_json(args.json, {**metadata("bench_memory", vars(args)), "results": results})
    print(f"\nwrote {args.json}")


if __name__ == "__main__":
    main()
