"""Speed of the ellipse fits: reduced (5x5) Gauss-Helmert adjustment against the dense textbook form.

For n = 50, 200, 1000, 5000 contour points of a slightly oblique circular
target (an ellipse with b/a = 0.9, semi-major axis n / (2 pi) px so the points
are ~1 px apart, as from border following; Gaussian noise sigma 0.3 px per
coordinate) it times, on one core (the process is pinned to one CPU, BLAS
threads = 1), the median over ``--repeats`` single calls (``time.perf_counter``,
all methods interleaved round by round):

* ``direct``: :func:`optivib.detect.fit_ellipse_direct` (Halir & Flusser);
* ``GH``: :func:`optivib.detect.fit_ellipse_gh` from the direct fit's start
  values to convergence (default ``center_tol_px`` 0.01), i.e. with
  ``initial=`` given; and ``GH total``: ``fit_ellipse_gh(points)``, the direct
  fit included;
* ``per iter``: cost of one Gauss-Helmert iteration, from fixed-iteration runs
  (``max_iter`` 4 minus ``max_iter`` 2, halved), so the fixed cost of a call is
  not in it;
* ``dense GH``: the textbook Gauss-Helmert adjustment as in the paper, the
  (n+5) x (n+5) matrix ``[[B Q B^T, A], [A^T, 0]]`` built and inverted each
  iteration, same start values and the same number of iterations (n = 50, 200
  only); its results are checked against ``fit_ellipse_gh`` (``|dp|``);
* ``cv2.fitEllipse``: OpenCV's direct fit (float32 points), for scale.

**Target:** a whole GH fit of 200 points (from the direct-fit start values to
convergence) in <= 0.3 ms.  A sanity table gives the centre error against the
truth in units of the predicted sigma and sigma0 against the noise sigma.

Run::

    /tmp/venv/bin/python benchmarks/bench_ellipse.py [--repeats 1000] [--seed 0]     # ~5 s
"""

from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):   # one core: before numpy loads
    os.environ.setdefault(_v, "1")

import argparse  # noqa: E402
import math  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import BENCH_DIR, OtherCpuLoad, format_table, load_average, metadata, write_json  # noqa: E402

SIZES = (50, 200, 1000, 5000)
DENSE_SIZES = (50, 200)
TARGET_N = 200
TARGET_S = 0.3e-3
NOISE_SIGMA_PX = 0.3
AXIS_RATIO = 0.9
ANGLE_RAD = 0.5


def contour(n: int, rng) -> tuple[np.ndarray, dict]:
    """n noisy points, ~1 px apart, on an ellipse of b/a = AXIS_RATIO at a non-integer centre."""
    a = n / (2 * math.pi) / (0.5 * (1 + AXIS_RATIO))       # perimeter ~ n px
    b = AXIS_RATIO * a
    c = np.array([a + 10.37, b + 12.81])
    t = np.sort(rng.uniform(0, 2 * math.pi, n))
    rot = np.array([[math.cos(ANGLE_RAD), -math.sin(ANGLE_RAD)], [math.sin(ANGLE_RAD), math.cos(ANGLE_RAD)]])
    pts = c + np.column_stack([a * np.cos(t), b * np.sin(t)]) @ rot.T + rng.normal(0, NOISE_SIGMA_PX, (n, 2))
    return pts, {"center_xy_px": c, "semi_axes_px": [a, b], "angle_rad": ANGLE_RAD}


def dense_gauss_helmert(pts: np.ndarray, p0, n_iter: int):
    """Textbook Gauss-Helmert, the (n+5) x (n+5) system inverted each iteration (the paper, Section 3).

    Unit weights (Q = I), linearised at the corrected observations l + v.
    """
    n = len(pts)
    l = pts.ravel()
    v = np.zeros(2 * n)
    x0, y0, a, b, phi = (float(q) for q in p0)
    Kinv = None
    rows = np.arange(n)
    for _ in range(n_iter):
        e = (l + v).reshape(n, 2)
        c, s = math.cos(phi), math.sin(phi)
        dx, dy = e[:, 0] - x0, e[:, 1] - y0
        xp, yp = c * dx + s * dy, -s * dx + c * dy
        gx, gy = 2 * xp / a ** 2, 2 * yp / b ** 2
        Bm = np.zeros((n, 2 * n))
        Bm[rows, 2 * rows] = c * gx - s * gy
        Bm[rows, 2 * rows + 1] = s * gx + c * gy
        A = np.column_stack([-(c * gx - s * gy), -(s * gx + c * gy), -2 * xp ** 2 / a ** 3, -2 * yp ** 2 / b ** 3,
                             2 * xp * yp * (1 / a ** 2 - 1 / b ** 2)])
        w = xp ** 2 / a ** 2 + yp ** 2 / b ** 2 - 1 - Bm @ v
        K = np.zeros((n + 5, n + 5))
        K[:n, :n] = Bm @ Bm.T                 # B Q B^T, Q = I
        K[:n, n:] = A
        K[n:, :n] = A.T
        Kinv = np.linalg.inv(K)
        sol = Kinv @ np.r_[-w, np.zeros(5)]
        v = Bm.T @ sol[:n]
        x0, y0, a, b, phi = np.array([x0, y0, a, b, phi]) + sol[n:]
    s0_2 = (v @ v) / (n - 5)
    return np.array([x0, y0, a, b, phi]), s0_2 * -Kinv[n:, n:]


def timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def pin_one_cpu() -> int | None:
    try:
        cpus = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpus[-1]})
        return cpus[-1]
    except (AttributeError, OSError):  # pragma: no cover - not on Linux
        return None


def warm_up(seconds: float = 1.0) -> None:
    """Run the fits for a while first: the first timed size otherwise pays for CPU clock ramp-up and caches."""
    from optivib.detect import fit_ellipse_gh

    pts, _ = contour(200, np.random.default_rng(12345))
    t_end = time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        fit_ellipse_gh(pts)


def run_size(n: int, repeats: int, rng) -> dict:
    import cv2

    from optivib.detect import fit_ellipse_direct, fit_ellipse_gh

    pts, truth = contour(n, rng)
    pts32 = pts.astype(np.float32)
    start = fit_ellipse_direct(pts)
    fit = fit_ellipse_gh(pts, start)
    p_start = np.r_[start.center_xy_px, start.semi_axes_px, start.angle_rad]
    methods = {
        "direct": lambda: fit_ellipse_direct(pts),
        "gh": lambda: fit_ellipse_gh(pts, start),
        "gh_total": lambda: fit_ellipse_gh(pts),
        "gh_2iter": lambda: fit_ellipse_gh(pts, start, center_tol_px=0.0, max_iter=2),
        "gh_4iter": lambda: fit_ellipse_gh(pts, start, center_tol_px=0.0, max_iter=4),
        "cv2_fitEllipse": lambda: cv2.fitEllipse(pts32),
    }
    dense = n in DENSE_SIZES
    if dense:
        methods["dense_gh"] = lambda: dense_gauss_helmert(pts, p_start, fit.n_iter)
    reps = {k: max(100, repeats * 200 // max(n, 200)) for k in methods}
    if dense:
        reps["dense_gh"] = max(10, repeats // (10 if n <= 50 else 50))
    for k, f in methods.items():                                # warm-up (caches, CPU clock)
        for _ in range(max(3, reps[k] // 10)):
            f()
    times = {k: [] for k in methods}
    for r in range(max(reps.values())):                         # interleaved rounds
        for k, f in methods.items():
            if r < reps[k]:
                times[k].append(timed(f))
    med = {k: float(np.median(v)) for k, v in times.items()}
    out = {"n": n, "truth": truth, "n_iter": fit.n_iter, "converged": fit.converged, "repeats": reps,
           "median_s": med, "per_iter_s": (med["gh_4iter"] - med["gh_2iter"]) / 2,
           "quartiles_s": {k: [float(np.percentile(v, 25)), float(np.percentile(v, 75))] for k, v in times.items()},
           "center_error_px": (fit.ellipse.center_xy_px - truth["center_xy_px"]).tolist(),
           "center_sigma_px": fit.center_sigma_px.tolist(), "sigma0_px": fit.sigma0_px}
    if dense:
        p_dense, cov_dense = dense_gauss_helmert(pts, p_start, fit.n_iter)
        p_fit = np.r_[fit.ellipse.center_xy_px, fit.ellipse.semi_axes_px, fit.ellipse.angle_rad]
        out["dense_per_iter_s"] = med["dense_gh"] / fit.n_iter
        out["dense_max_abs_param_diff"] = float(np.abs(p_dense - p_fit).max())
        out["dense_max_rel_cov_diff"] = float(np.abs(cov_dense - fit.cov).max() / np.abs(cov_dense).max())
    return out


def us(t) -> str:
    return "-" if t is None else f"{t * 1e6:.0f}" if t * 1e6 >= 100 else f"{t * 1e6:.1f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--repeats", type=int, default=1000,
                    help="timed calls per method for n <= 200 (default 1000; fewer for larger n and the dense GH)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the contour noise (default 0)")
    ap.add_argument("--json", type=Path, default=BENCH_DIR / "bench_ellipse.json", help="output JSON")
    args = ap.parse_args(argv)
    if args.repeats < 10:
        ap.error("--repeats: at least 10")

    cpu = pin_one_cpu()
    rng = np.random.default_rng(args.seed)
    load0 = load_average()
    other = OtherCpuLoad()
    warm_up()
    t_all = time.perf_counter()
    results = []
    for n in SIZES:
        t0 = time.perf_counter()
        results.append(run_size(n, args.repeats, rng))
        print(f"  n={n}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    elapsed = time.perf_counter() - t_all
    other_cores = other.cores()

    rows = []
    for r in results:
        m = r["median_s"]
        rows.append([r["n"], f"{r['truth']['semi_axes_px'][0]:.0f}", r["n_iter"], us(m["direct"]), us(m["gh"]),
                     us(r["per_iter_s"]), us(m["gh_total"]), us(m.get("dense_gh")), us(r.get("dense_per_iter_s")),
                     f"{m['dense_gh'] / m['gh']:.0f}x" if "dense_gh" in m else "-", us(m["cv2_fitEllipse"])])
    print(f"\noptivib ellipse fits: median time per call in microseconds, one core (CPU {cpu}), "
          f"noise sigma {NOISE_SIGMA_PX} px, b/a {AXIS_RATIO}, seed {args.seed}")
    print(format_table(["n points", "a px", "GH iter", "direct", "GH", "GH per iter", "GH total", "dense GH",
                        "dense per iter", "dense/GH", "cv2.fitEllipse"], rows))
    print("GH: fit_ellipse_gh from the direct fit's start values to convergence (centre_tol 0.01 px); GH total:\n"
          "  with the direct fit; per iter: (4 iterations - 2 iterations) / 2; dense GH: the (n+5)x(n+5) textbook\n"
          "  system inverted per iteration, same start and iterations.")
    tgt = next(r for r in results if r["n"] == TARGET_N)
    verdicts = {k: tgt["median_s"][k] <= TARGET_S for k in ("gh", "gh_total")}
    print(f"target: GH fit of {TARGET_N} points <= {TARGET_S * 1e3:.1f} ms: from start values "
          f"{us(tgt['median_s']['gh'])} us {'ok' if verdicts['gh'] else 'OFF'}; with the direct fit "
          f"{us(tgt['median_s']['gh_total'])} us {'ok' if verdicts['gh_total'] else 'OFF'}")

    san = []
    for r in results:
        z = np.abs(np.array(r["center_error_px"]) / np.array(r["center_sigma_px"]))
        san.append([r["n"], "yes" if r["converged"] else "NO", f"{np.abs(r['center_error_px']).max():.4f}",
                    f"{max(r['center_sigma_px']):.4f}", f"{z.max():.2f}", f"{r['sigma0_px'] / NOISE_SIGMA_PX:.3f}",
                    f"{r['dense_max_abs_param_diff']:.1e}" if "dense_max_abs_param_diff" in r else "-",
                    f"{r['dense_max_rel_cov_diff']:.1e}" if "dense_max_rel_cov_diff" in r else "-"])
    print("\nsanity: GH result against the truth and the dense GH")
    print(format_table(["n points", "converged", "max |centre err| px", "centre sigma px", "max |err|/sigma",
                        "sigma0/noise", "|GH - dense| params", "cov rel diff"], san))
    other_text = "?" if other_cores is None else f"{other_cores:.2f}"
    print(f"\nload average {load0} -> {load_average()}; other processes used {other_text} CPUs during the run "
          f"(timings are pessimistic when that is not ~0); total {elapsed:.0f} s")

    out = metadata("bench_ellipse", {k: v for k, v in vars(args).items()})
    out.update(seeds={"noise": args.seed}, pinned_cpu=cpu,
               blas_threads={v: os.environ.get(v) for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
                                                            "MKL_NUM_THREADS")},
               setup={"sizes": SIZES, "dense_sizes": DENSE_SIZES, "noise_sigma_px": NOISE_SIGMA_PX,
                      "axis_ratio": AXIS_RATIO, "angle_rad": ANGLE_RAD, "point_spacing_px": 1.0},
               targets={"n": TARGET_N, "gh_fit_max_s": TARGET_S, "met": verdicts},
               load_average=[load0, load_average()], other_cpu_cores=other_cores, elapsed_s=elapsed,
               results=results)
    write_json(args.json, out)
    print(f"wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
