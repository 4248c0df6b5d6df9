"""The 6-DOF TCP pipeline of Mäkinen et al. on the synthetic crane scene: their Tables II-V.

:func:`optivib.synth._crane.crane_pose_scene` runs the paper's test path (rectangle laps, closer to
the wall, laps, back; quintic segments) at 30 Hz, seen by a SLAM-like source in its own map frame and
a marker on the TCP with a lever arm in a mocap frame, each with its own noise per DOF and dropouts,
plus an encoder-like reference.  :func:`optivib.synth._crane.run_crane_fusion` calibrates the frames
(Table II: ICP RMS), estimates the lever arm, takes per-DOF weights from the reference over the first
20 s (Table III) and fuses with the fallback logic; the errors against the truth are Tables IV
(mean absolute) and V (maximum absolute), on all samples and on the samples where both sources were
available.

Run::

    python benchmarks/bench_pose_fusion.py [--seed 0] [--slam-scale 1.0]

prints the tables and writes ``benchmarks/bench_pose_fusion.json`` and ``bench_pose_fusion.md``.
"""

from __future__ import annotations

import argparse
import collections
import sys
import time
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import BENCH_DIR, metadata, write_json  # noqa: E402

from optivib.pose import errors_markdown  # noqa: E402
from optivib.synth._crane import crane_pose_scene, run_crane_fusion  # noqa: E402


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--slam-scale", type=float, default=1.0, help="scale of the SLAM map (monocular: != 1)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    sc = crane_pose_scene(seed=args.seed, slam_scale=args.slam_scale)
    r = run_crane_fusion(sc, slam_scale=args.slam_scale != 1.0)
    md = ["# 6-DOF TCP pose on the synthetic crane scene (Mäkinen et al., Tables II-V)", "",
          f"seed {args.seed}, {sc.truth.n} samples at {sc.frames['rate_hz']:g} Hz over {sc.frames['duration_s']:g} s; "
          f"SLAM map scale {args.slam_scale:g}", "",
          "## Table II: ICP matching RMS error", "", "| source | ICP RMS (mm) | time-correspondence fit RMS (mm) |",
          "|---|---|---|",
          f"| slam | {1000 * r.icp_fits['slam'].rms_m:.2f} | {1000 * r.time_fits['slam'].rms_m:.2f} |",
          f"| marker | {1000 * r.icp_fits['marker'].rms_m:.2f} | {1000 * r.time_fits['tcp'].rms_m:.2f} "
          "(tool point, after the lever arm) |", "",
          f"Lever arm (marker body frame): ({', '.join(f'{1000 * v:.2f}' for v in r.lever.l_m)}) ± "
          f"({', '.join(f'{1000 * v:.2f}' for v in r.lever.sigma_l_m)}) mm; true "
          f"({', '.join(f'{1000 * v:.0f}' for v in sc.frames['lever_m'])}) mm.", "",
          "## Table III: weights", "", r.weights.to_markdown(), "",
          "## Tables IV-V: all samples", "", errors_markdown([r.errors[k] for k in ("slam", "marker", "fused")]), "",
          "## Tables IV-V: samples where both sources were available", "",
          errors_markdown([r.errors_both[k] for k in ("slam", "marker", "fused")]), "",
          "Measured / predicted fused variance per DOF (x, y, z, gamma_x, gamma_y, gamma_z): "
          + ", ".join(f"{v:.3f}" for v in r.variance_ratio), "",
          "States: " + ", ".join(f"{k} {v}" for k, v in collections.Counter(r.fused.state).items()), "",
          "Transitions: " + "; ".join(f"{t:.2f} s {a} -> {b}" for t, a, b in r.fused.transitions), ""]
    text = "\n".join(md)
    print(text)
    meta = metadata("bench_pose_fusion.py", vars(args))
    meta["elapsed_s"] = time.perf_counter() - t0

    def tab(e):
        return {"n": e.n, "mean_abs": e.mean_abs, "max_abs": e.max_abs, "rms": e.rms}

    write_json(BENCH_DIR / "bench_pose_fusion.json", {
        **meta, "icp_rms_m": {k: f.rms_m for k, f in r.icp_fits.items()},
        "lever_m": r.lever.l_m, "sigma_lever_m": r.lever.sigma_l_m, "true_lever_m": sc.frames["lever_m"],
        "weights": r.weights.weights, "errors": {k: tab(e) for k, e in r.errors.items()},
        "errors_both_available": {k: tab(e) for k, e in r.errors_both.items()},
        "variance_ratio": r.variance_ratio, "states": dict(collections.Counter(r.fused.state)),
        "transitions": r.fused.transitions})
    (BENCH_DIR / "bench_pose_fusion.md").write_text(text)


if __name__ == "__main__":
    main()
