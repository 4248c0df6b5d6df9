"""Accuracy of the vision + accelerometer fusion against vision alone and the accelerometer alone.

A synthetic boom tip (all analytic, SI units inside): a 100 mm minimum-jerk
rigid move from 4 s to 9 s plus three vibration modes, 2.3 / 7.1 / 13.7 Hz,
0.8 / 0.5 / 0.3 mm, over ``--duration`` s (default 30).  The accelerometer
samples the true acceleration at 500 Hz with a bias of 0.05 m/s^2 drifting
linearly by 0.02 m/s^2 over the record, plus white noise of sigma_acc per
sample; the camera samples the displacement at 30 or 60 Hz, 3.7 ms off the
IMU grid, with white noise of sigma_vis (reported as the per-sample sigma) and
1 % dropouts (valid = 0).

For every (vision rate, sigma_vis, sigma_acc) and seed:

* ``smoother``: :func:`optivib.fusion.fuse_imu_vision`, all defaults
  (accelerometer noise from the spectrum, bias walk by maximum likelihood,
  RTS smoother);
* ``filter``: the same noise parameters, causal Kalman filter only;
* ``vision``: :func:`optivib.fusion.vision_only`, cubic spline to 500 Hz;
* ``imu``: :func:`optivib.fusion.imu_only` = ``optivib.sensors.integrate_displacement``,
  Butterworth band-pass 1-40 Hz + frequency-domain double integration (Yang et al., Sec. 4).

Errors are against the true displacement at the IMU times, over
``[1 s, T - 1 s]`` (the filter's start-up and the IMU-only taper left out):

* ``RMS``: of the total error, um.  IMU-only has no rigid motion, by design: tens of mm.
* ``band RMS``: of the error after a zero-phase 4th-order Butterworth 1.5-30 Hz
  band-pass (the vibration band; fair to the IMU-only baseline), um.
* ``honesty``: RMS of error / reported sigma, pooled over the seeds (target 0.8-1.25), for
  smoother and filter (the JSON also has the per-run std and mean of error / sigma).
* ``NIS``: mean normalised innovation squared of the vision samples (~1), and
  how many runs fall inside its 95 % interval.

Values are the median over the seeds (each case has its own seeds).

Run::

    /tmp/venv/bin/python benchmarks/bench_fusion.py [--seeds 3] [--seed 0] [--duration 30]   # ~45 s
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import BENCH_DIR, format_table, metadata, write_json  # noqa: E402

FS_IMU_HZ = 500.0
VISION_RATES_HZ = (30.0, 60.0)
SIGMA_VIS_MM = (0.02, 0.05, 0.2)
SIGMA_ACC_M_S2 = (0.005, 0.02, 0.08)
BIAS_M_S2, DRIFT_M_S2 = 0.05, 0.02
VIS_OFFSET_S = 0.0037
DROPOUT_FRACTION = 0.01
MODES = ((2.3, 0.8e-3, 0.3), (7.1, 0.5e-3, 1.2), (13.7, 0.3e-3, 2.0))
MOVE_START_S, MOVE_M, MOVE_S = 4.0, 0.1, 5.0
IMU_BAND_HZ = (1.0, 40.0)
ERROR_BAND_HZ = (1.5, 30.0)
EDGE_S = 1.0
TARGET_HONESTY = (0.8, 1.25)


def boom_tip(t):
    tau = np.clip((t - MOVE_START_S) / MOVE_S, 0.0, 1.0)
    p = MOVE_M * (10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5)
    a = MOVE_M * (60 * tau - 180 * tau ** 2 + 120 * tau ** 3) / MOVE_S ** 2
    for f, amp, ph in MODES:
        w = 2 * np.pi * f
        p = p + amp * np.sin(w * t + ph)
        a = a - w * w * amp * np.sin(w * t + ph)
    return p, a


def make_scene(duration_s, fs_vis_hz, sigma_vis_m, sigma_acc_m_s2, seed):
    rng = np.random.default_rng(seed)
    t_imu = np.arange(int(duration_s * FS_IMU_HZ)) / FS_IMU_HZ
    p_imu, a_imu = boom_tip(t_imu)
    acc = a_imu + BIAS_M_S2 + DRIFT_M_S2 * t_imu / duration_s + rng.normal(0.0, sigma_acc_m_s2, t_imu.size)
    t_vis = VIS_OFFSET_S + np.arange(int((duration_s - VIS_OFFSET_S) * fs_vis_hz)) / fs_vis_hz
    z = boom_tip(t_vis)[0] + rng.normal(0.0, sigma_vis_m, t_vis.size)
    valid = rng.random(t_vis.size) >= DROPOUT_FRACTION
    z[~valid] = np.nan
    return dict(t_imu=t_imu, acc=acc, p_true=p_imu, t_vis=t_vis, z=z, valid=valid,
                sigma=np.full(t_vis.size, sigma_vis_m))


def run_case(duration_s, fs_vis_hz, sigma_vis_mm, sigma_acc, seed) -> dict:
    from scipy.signal import butter, sosfiltfilt

    from optivib.fusion import fuse_imu_vision, imu_only, vision_only

    s = make_scene(duration_s, fs_vis_hz, sigma_vis_mm * 1e-3, sigma_acc, seed)
    t = s["t_imu"]
    t0 = time.perf_counter()
    sm = fuse_imu_vision(t, s["acc"], s["t_vis"], s["z"], s["sigma"], vis_valid=s["valid"])
    fuse_s = time.perf_counter() - t0
    fl = fuse_imu_vision(t, s["acc"], s["t_vis"], s["z"], s["sigma"], vis_valid=s["valid"], smoother=False,
                         accel_noise_m_s2=sm.settings["accel_noise_m_s2"],
                         bias_random_walk_m_s3=sm.settings["bias_random_walk_m_s3"])
    vo = vision_only(t, s["t_vis"], s["z"], valid=s["valid"])
    io = imu_only(t, s["acc"], IMU_BAND_HZ).disp_m
    win = (t >= EDGE_S) & (t <= t[-1] - EDGE_S)
    sos = butter(4, ERROR_BAND_HZ, btype="bandpass", fs=FS_IMU_HZ, output="sos")
    trim = int(EDGE_S * FS_IMU_HZ)

    def rms_um(x):
        return 1e6 * float(np.sqrt(np.mean(np.square(x[win]))))

    def band_rms_um(x):
        e = sosfiltfilt(sos, np.nan_to_num(x))[trim:-trim]
        return 1e6 * float(np.sqrt(np.mean(e ** 2)))

    out = {"seed": seed, "fuse_s": fuse_s}
    for name, est in (("smoother", sm.disp_m), ("filter", fl.disp_m), ("vision", vo), ("imu", io)):
        err = est - s["p_true"]
        out[name] = {"rms_um": rms_um(err), "band_rms_um": band_rms_um(err)}
    for name, res in (("smoother", sm), ("filter", fl)):
        z = ((res.disp_m - s["p_true"]) / res.sigma_m)[win]
        out[name].update(honesty=float(np.std(z)), mean_z=float(np.mean(z)), rms_z=float(np.sqrt(np.mean(z ** 2))),
                         median_sigma_um=1e6 * float(np.median(res.sigma_m[win])))
    out.update(nis_mean=sm.nis_mean, nis_interval_95=list(sm.nis_interval_95), consistent=sm.consistent,
               accel_noise_m_s2=sm.settings["accel_noise_m_s2"],
               accel_noise_ratio=sm.settings["accel_noise_m_s2"] / sigma_acc,
               bias_random_walk_m_s3=sm.settings["bias_random_walk_m_s3"],
               bias_walk_on_grid_edge=sm.settings["bias_random_walk_grid"]["on_edge"])
    return out


def median_of(runs, *keys):
    vals = []
    for r in runs:
        v = r
        for k in keys:
            v = v[k]
        vals.append(v)
    return float(np.median(vals))


def verdict(h) -> str:
    lo, hi = TARGET_HONESTY
    return "ok" if lo <= h <= hi else "OFF"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3, help="seeds per case (default 3)")
    ap.add_argument("--seed", type=int, default=0, help="first seed (default 0); case i uses seed + 100 i + k")
    ap.add_argument("--duration", type=float, default=30.0, help="record length, s (default 30)")
    ap.add_argument("--json", type=Path, default=BENCH_DIR / "bench_fusion.json", help="output JSON")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error("--seeds: at least 1")
    if args.duration < MOVE_START_S + MOVE_S + 2 * EDGE_S:
        ap.error(f"--duration: at least {MOVE_START_S + MOVE_S + 2 * EDGE_S:g} s (the rigid move ends at 9 s)")

    t_all = time.perf_counter()
    cases = []
    for fs_vis in VISION_RATES_HZ:
        for sv in SIGMA_VIS_MM:
            for sa in SIGMA_ACC_M_S2:
                t0 = time.perf_counter()
                # distinct seeds per case, so that the cases' noise draws are independent
                seeds = [args.seed + 100 * len(cases) + k for k in range(args.seeds)]
                runs = [run_case(args.duration, fs_vis, sv, sa, seed) for seed in seeds]
                cases.append({"fs_vis_hz": fs_vis, "sigma_vis_mm": sv, "sigma_acc_m_s2": sa, "seeds": seeds,
                              "runs": runs})
                print(f"  {fs_vis:g} Hz, sigma_vis {sv:g} mm, sigma_acc {sa:g} m/s^2: "
                      f"{time.perf_counter() - t0:.1f} s", file=sys.stderr)
    elapsed = time.perf_counter() - t_all

    rows, band_rows = [], []
    for c in cases:
        r = c["runs"]
        label = [f"{c['fs_vis_hz']:g}", f"{c['sigma_vis_mm']:g}", f"{c['sigma_acc_m_s2']:g}"]
        c["median"] = {name: {k: median_of(r, name, k) for k in r[0][name]} for name in
                       ("smoother", "filter", "vision", "imu")}
        c["median"].update(nis_mean=median_of(r, "nis_mean"), accel_noise_ratio=median_of(r, "accel_noise_ratio"),
                           bias_random_walk_m_s3=median_of(r, "bias_random_walk_m_s3"))
        c["n_consistent"] = int(sum(x["consistent"] for x in r))
        # sigma honesty pooled over the seeds (one seed has few independent errors when the crossover is low)
        c["honesty_pooled"] = {name: float(np.sqrt(np.mean([x[name]["rms_z"] ** 2 for x in r])))
                               for name in ("smoother", "filter")}
        m = c["median"]
        hs, hf = c["honesty_pooled"]["smoother"], c["honesty_pooled"]["filter"]
        rows.append(label + [f"{m['smoother']['rms_um']:.1f}", f"{m['filter']['rms_um']:.1f}",
                             f"{m['vision']['rms_um']:.1f}", f"{m['imu']['rms_um'] / 1e3:.1f}e3",
                             f"{m['vision']['rms_um'] / m['smoother']['rms_um']:.1f}",
                             f"{hs:.2f} {verdict(hs)}", f"{hf:.2f} {verdict(hf)}",
                             f"{m['nis_mean']:.3f}", f"{c['n_consistent']}/{len(r)}"])
        band_rows.append(label + [f"{m['smoother']['band_rms_um']:.1f}", f"{m['filter']['band_rms_um']:.1f}",
                                  f"{m['vision']['band_rms_um']:.1f}", f"{m['imu']['band_rms_um']:.1f}",
                                  f"{m['accel_noise_ratio']:.3f}", f"{m['bias_random_walk_m_s3']:.2g}",
                                  f"{m['smoother']['median_sigma_um']:.1f}"])

    print(f"\noptivib.fusion.fuse_imu_vision: boom tip, {args.duration:g} s, IMU {FS_IMU_HZ:g} Hz, "
          f"{args.seeds} seeds (median); errors in um over [{EDGE_S:g} s, T - {EDGE_S:g} s]")
    print(format_table(["vis Hz", "sigma_vis mm", "sigma_acc m/s2", "smoother RMS", "filter RMS", "vision RMS",
                        "IMU RMS", "vision/smoother", "honesty smoother", "honesty filter", "NIS",
                        "NIS in 95%"], rows))
    print(f"\nvibration band: error after a zero-phase Butterworth {ERROR_BAND_HZ[0]:g}-{ERROR_BAND_HZ[1]:g} Hz "
          f"band-pass (IMU-only processed with {IMU_BAND_HZ[0]:g}-{IMU_BAND_HZ[1]:g} Hz), um; "
          "noise est/true; ML bias walk; median smoother sigma")
    print(format_table(["vis Hz", "sigma_vis mm", "sigma_acc m/s2", "smoother", "filter", "vision", "IMU",
                        "noise est/true", "bias walk m/s3", "sigma um"], band_rows))
    all_runs = [r for c in cases for r in c["runs"]]
    pooled = {"nis_mean": float(np.mean([r["nis_mean"] for r in all_runs])),
              "n_consistent": int(sum(r["consistent"] for r in all_runs)), "n_runs": len(all_runs),
              "median_fuse_s": float(np.median([r["fuse_s"] for r in all_runs]))}
    print(f"honesty: RMS(error / reported sigma) pooled over the seeds, target "
          f"{TARGET_HONESTY[0]}-{TARGET_HONESTY[1]}; IMU RMS: no rigid motion by design")
    print(f"all runs: mean NIS {pooled['nis_mean']:.3f}, {pooled['n_consistent']}/{pooled['n_runs']} inside their "
          f"95 % interval (expect ~95 %); fuse_imu_vision with default noise parameters "
          f"{pooled['median_fuse_s']:.2f} s per run (median; {args.duration * FS_IMU_HZ:.0f} IMU samples); "
          f"total {elapsed:.0f} s")

    out = metadata("bench_fusion", dict(vars(args)))
    out.update(seeds={"first": args.seed, "per_case": args.seeds, "rule": "seed + 100 * case index + k"},
               setup={"fs_imu_hz": FS_IMU_HZ, "vision_rates_hz": VISION_RATES_HZ, "sigma_vis_mm": SIGMA_VIS_MM,
                      "sigma_acc_m_s2": SIGMA_ACC_M_S2, "bias_m_s2": BIAS_M_S2, "drift_m_s2": DRIFT_M_S2,
                      "vis_offset_s": VIS_OFFSET_S, "dropout_fraction": DROPOUT_FRACTION,
                      "modes_f_hz_amp_m_phase_rad": MODES,
                      "rigid_move": {"start_s": MOVE_START_S, "distance_m": MOVE_M, "duration_s": MOVE_S,
                                     "profile": "minimum jerk"},
                      "imu_only_band_hz": IMU_BAND_HZ, "error_band_hz": ERROR_BAND_HZ, "edge_s": EDGE_S},
               targets={"sigma_honesty": TARGET_HONESTY}, elapsed_s=elapsed, pooled=pooled, cases=cases)
    write_json(args.json, out)
    print(f"wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
