"""Speed of the D-H forward kinematics (optivib.kinematics) on a million joint samples.

For the two preset models - ``concrete-pump`` (4 joints, Yang et al. Table 1)
and ``crane-6dof`` (6 joints, Mäkinen et al. Table I structure, example
lengths) - draws ``--samples`` joint vectors uniformly within the joint limits
(seeded) and times, interleaved round by round, the median (and minimum) over
``--repeats`` calls (``time.perf_counter``):

* ``fk``: :meth:`Chain.fk` - TCP transforms (n, 4, 4) and the joint-limit
  flags.  **Target: <= 1 s for 10^6 samples**, both models;
* ``quaternion``: ``Poses.quaternion_xyzw`` of that result
  (``scipy.spatial.transform.Rotation.from_matrix``), separately;
* ``frames``: :meth:`Chain.frames` (every link frame, (n, n_joints + 1, 4, 4))
  on ``--frames-samples`` samples (the full size would need 0.6-0.9 GB),
  reported scaled to 10^6 samples;
* ``Eq. 9``: :func:`concrete_pump_closed_form` (position only, pump only),
  the floor for this boom;
* ``matmul``: a straightforward vectorised alternative for scale - one
  (n, 4, 4) D-H matrix per link and ``np.matmul`` down the chain (fewer
  repeats, it is slow).

Sanity columns: ``max |fk - Eq. 9|`` (pump) and ``max |fk - matmul|`` over
all samples, m.  Other processes' CPU use during the run is printed; the
timings are pessimistic when it is not ~0.

Run::

    /tmp/venv/bin/python benchmarks/bench_kinematics.py [--samples 1000000] [--repeats 7] [--seed 0]   # ~40 s
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import BENCH_DIR, OtherCpuLoad, format_table, load_average, metadata, write_json  # noqa: E402

from optivib.kinematics import Chain, concrete_pump_closed_form  # noqa: E402

MODELS = ("concrete-pump", "crane-6dof")
TARGET_S = 1.0
TARGET_N = 10 ** 6


def joint_samples(chain: Chain, n: int, rng) -> np.ndarray:
    lim = chain.limits
    lo = np.where(np.isfinite(lim[:, 0]), lim[:, 0], -math.pi)
    hi = np.where(np.isfinite(lim[:, 1]), lim[:, 1], math.pi)
    return rng.uniform(lo, hi, size=(n, chain.n_joints))


def matmul_fk(chain: Chain, q: np.ndarray) -> np.ndarray:
    """Baseline: build every link's (n, 4, 4) standard D-H matrix and multiply down the chain."""
    n = q.shape[0]
    T = np.broadcast_to(chain.base, (n, 4, 4))
    for i, lk in enumerate(chain.links):
        theta = lk.theta_offset_rad + (q[:, i] if lk.kind == "revolute" else 0.0)
        d = lk.d_m + (q[:, i] if lk.kind == "prismatic" else 0.0)
        ct, st = np.cos(theta) * np.ones(n), np.sin(theta) * np.ones(n)
        ca, sa = math.cos(lk.alpha_rad), math.sin(lk.alpha_rad)
        A = np.zeros((n, 4, 4))
        A[:, 0, 0], A[:, 0, 1], A[:, 0, 2], A[:, 0, 3] = ct, -st * ca, st * sa, lk.a_m * ct
        A[:, 1, 0], A[:, 1, 1], A[:, 1, 2], A[:, 1, 3] = st, ct * ca, -ct * sa, lk.a_m * st
        A[:, 2, 1], A[:, 2, 2], A[:, 2, 3] = sa, ca, d
        A[:, 3, 3] = 1.0
        T = T @ A
    return T @ chain.tool


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def run_model(name: str, n: int, n_frames: int, repeats: int, rng) -> dict:
    chain = Chain.preset(name)
    if chain.convention != "standard":  # pragma: no cover - the matmul baseline is standard D-H only
        raise SystemExit(f"{name}: the baseline needs a standard D-H chain")
    q = joint_samples(chain, n, rng)
    qf = q[:n_frames]
    tcp = chain.fk(q)  # warm-up and the sanity checks
    _ = chain.frames(qf[:1000])
    times: dict[str, list[float]] = {"fk": [], "quaternion": [], "frames": []}
    if name == "concrete-pump":
        times["eq9"] = []
    for _ in range(repeats):
        times["fk"].append(timed(lambda: chain.fk(q)))
        p = chain.fk(q)
        times["quaternion"].append(timed(lambda: p.quaternion_xyzw))
        times["frames"].append(timed(lambda: chain.frames(qf)))
        if "eq9" in times:
            times["eq9"].append(timed(lambda: concrete_pump_closed_form(q)))
    base_T = None
    times["matmul"] = []
    for _ in range(max(1, min(3, repeats))):
        t0 = time.perf_counter()
        base_T = matmul_fk(chain, q)
        times["matmul"].append(time.perf_counter() - t0)
    out = {"model": name, "n_joints": chain.n_joints, "samples": n, "frames_samples": int(qf.shape[0]),
           "repeats": repeats,
           "median_s": {k: float(np.median(v)) for k, v in times.items()},
           "min_s": {k: float(np.min(v)) for k, v in times.items()},
           "times_s": times,
           "max_abs_fk_minus_matmul_m": float(np.abs(tcp.T - base_T).max()),
           "within_limits_fraction": float(tcp.within_limits.mean())}
    if name == "concrete-pump":
        out["max_abs_fk_minus_eq9_m"] = float(np.abs(tcp.position_m - concrete_pump_closed_form(q)).max())
    return out


def fmt_s(v) -> str:
    return "-" if v is None else f"{v:.3f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=TARGET_N, help=f"joint samples per model (default {TARGET_N})")
    ap.add_argument("--frames-samples", type=int, default=100_000,
                    help="samples for the frames() timing (default 100000; memory ~ n x (joints+1) x 128 B)")
    ap.add_argument("--repeats", type=int, default=7, help="timed calls per method (default 7; matmul: <= 3)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the joint samples (default 0)")
    ap.add_argument("--json", type=Path, default=BENCH_DIR / "bench_kinematics.json", help="output JSON")
    args = ap.parse_args(argv)
    if args.samples < 1000 or args.repeats < 1 or args.frames_samples < 1000:
        ap.error("--samples and --frames-samples: at least 1000; --repeats: at least 1")
    n_frames = min(args.frames_samples, args.samples)

    rng = np.random.default_rng(args.seed)
    load0 = load_average()
    other = OtherCpuLoad()
    t_all = time.perf_counter()
    results = []
    for name in MODELS:
        t0 = time.perf_counter()
        results.append(run_model(name, args.samples, n_frames, args.repeats, rng))
        print(f"  {name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    elapsed = time.perf_counter() - t_all
    other_cores = other.cores()

    scale = TARGET_N / args.samples
    rows, verdicts = [], {}
    for r in results:
        m, lo = r["median_s"], r["min_s"]
        fk_1e6 = m["fk"] * scale
        verdicts[r["model"]] = fk_1e6 <= TARGET_S
        rows.append([r["model"], r["n_joints"], f"{r['samples']:,}", fmt_s(m["fk"]), fmt_s(lo["fk"]),
                     f"{m['fk'] / r['samples'] * 1e9:.0f}", "ok" if verdicts[r["model"]] else "SLOW",
                     fmt_s(m["quaternion"]), fmt_s(m["frames"] * TARGET_N / r["frames_samples"]),
                     fmt_s(m.get("eq9")), fmt_s(m["matmul"]), f"{m['matmul'] / m['fk']:.1f}x"])
    print(f"\noptivib.kinematics forward kinematics: seconds per call, median (and min) of {args.repeats} "
          f"(matmul: of {min(3, args.repeats)}), {args.samples:,} samples within the joint limits, seed {args.seed}")
    print(format_table(["model", "joints", "samples", "fk", "fk min", "ns/sample", f"<= {TARGET_S:g} s/1e6",
                        "quaternion", "frames /1e6", "Eq. 9", "matmul", "matmul/fk"], rows))
    print("fk: Chain.fk (TCP transforms + limit flags); quaternion: Poses.quaternion_xyzw (scipy Rotation);\n"
          f"frames: Chain.frames on {n_frames:,} samples, scaled to 1e6; Eq. 9: concrete_pump_closed_form\n"
          "(position only); matmul: (n, 4, 4) D-H matrix per link and np.matmul down the chain.")
    san = [[r["model"], f"{r['max_abs_fk_minus_eq9_m']:.1e}" if "max_abs_fk_minus_eq9_m" in r else "-",
            f"{r['max_abs_fk_minus_matmul_m']:.1e}", f"{r['within_limits_fraction']:.3f}"] for r in results]
    print("\nsanity (m): the FK against Eq. 9 and against the matmul baseline, over all samples")
    print(format_table(["model", "max |fk - Eq. 9|", "max |fk - matmul|", "within limits"], san))
    other_text = "?" if other_cores is None else f"{other_cores:.2f}"
    print(f"\nload average {load0} -> {load_average()}; other processes used {other_text} CPUs during the run "
          f"(timings are pessimistic when that is not ~0); total {elapsed:.0f} s")

    out = metadata("bench_kinematics", {k: v for k, v in vars(args).items()})
    out.update(seeds={"joints": args.seed},
               targets={"fk_max_s_per_1e6_samples": TARGET_S, "met": verdicts},
               load_average=[load0, load_average()], other_cpu_cores=other_cores, elapsed_s=elapsed,
               results=results)
    write_json(args.json, out)
    print(f"wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
