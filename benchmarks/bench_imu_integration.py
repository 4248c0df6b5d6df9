"""Why the IMU displacement is integrated in the frequency domain: time- vs frequency-domain double integration.

Synthetic vertical accelerometer records at 500 Hz (the paper's IMU rate,
Yang et al., Section 5), 1 and 10 minutes long: the sensor stands still
for the first 10 s (static initialisation, detected by
:func:`optivib.sensors.static_interval`), then a vibration of three tones
fades in over 5 s - 1.7 Hz / 2.0 mm, 4.3 Hz / 0.8 mm, 11.9 Hz / 0.2 mm -
with its exact second derivative as the acceleration.  On top: gravity, a
constant bias, a linear drift of the bias (m/s^2 per minute), and white
noise, in the combinations of ``SCENARIOS``.

Each record is integrated twice, with the same static removal and the same
zero-phase Butterworth band-pass (0.5-40 Hz, order 4, ``sosfiltfilt``):

* ``frequency``: :func:`optivib.sensors.integrate_displacement` (taper
  the ends, zero-pad, FFT, divide by (i 2 pi f)^2 in the band - Eq. 7-8);
* ``time``: :func:`optivib.sensors.integrate_time_domain` (cumulative
  trapezoid twice, from zero velocity and displacement).

Errors are displacement - truth in mm over the samples that the frequency-
domain result marks valid (both methods on the same samples, i.e. without
the tapered first and last 2 s): ``final`` at the last of them, ``max |e|``
and ``RMS``.  ``floor`` is the RMS displacement that the band-passed white
noise alone produces (``sqrt(int S_a |H|^4 / (2 pi f)^4 df)``): no
band-limited estimate can do better.  Medians over ``--seeds`` noise seeds.

Run::

    /tmp/venv/bin/python benchmarks/bench_imu_integration.py [--seeds 3]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import BENCH_DIR, format_table, metadata, write_json  # noqa: E402

FS_HZ = 500.0
G = 9.80665
BAND_HZ = (0.5, 40.0)
ORDER = 4
REST_S = 10.0
ONSET_S = 5.0
TONES = ((1.7, 2.0e-3, 0.3), (4.3, 0.8e-3, 1.1), (11.9, 0.2e-3, 2.0))  # (f_hz, amplitude_m, phase_rad)
DURATIONS_S = (60.0, 600.0)
#: (label, noise sigma m/s^2, bias m/s^2, bias drift rate m/s^2 per minute).  "Low noise" is 1e-3 m/s^2
#: (100 ug, a navigation-grade sensor) rather than 0: no sensor is noise-free, and the stationarity test
#: compares trends with the noise.  0.003 m/s^2/min is a strong thermal drift of a MEMS bias.
SCENARIOS = (
    ("low noise", 0.001, 0.0, 0.0),
    ("bias", 0.001, 0.05, 0.0),
    ("bias + drift", 0.001, 0.05, 0.003),
    ("noise 0.005", 0.005, 0.05, 0.0),
    ("noise 0.02 + drift", 0.02, 0.05, 0.003),
    ("noise 0.05 + drift", 0.05, 0.2, 0.01),
)


def truth(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Displacement (m) and acceleration (m/s^2): at rest, then the tones fade in (quintic smooth step)."""
    s = np.zeros_like(t)
    ds = np.zeros_like(t)
    dds = np.zeros_like(t)
    for f, amp, ph in TONES:
        w = 2 * np.pi * f
        s += amp * np.sin(w * t + ph)
        ds += amp * w * np.cos(w * t + ph)
        dds -= amp * w ** 2 * np.sin(w * t + ph)
    u = np.clip((t - REST_S) / ONSET_S, 0, 1)
    inside = (u > 0) & (u < 1)
    e = 6 * u ** 5 - 15 * u ** 4 + 10 * u ** 3
    de = np.where(inside, (30 * u ** 4 - 60 * u ** 3 + 30 * u ** 2) / ONSET_S, 0.0)
    dde = np.where(inside, (120 * u ** 3 - 180 * u ** 2 + 60 * u) / ONSET_S ** 2, 0.0)
    return e * s, dde * s + 2 * de * ds + e * dds


def noise_floor_m(sigma: float) -> float:
    """RMS displacement of white acceleration noise after the band-pass (|H|^4: filtfilt) and 1/(2 pi f)^2."""
    from scipy.signal import butter, sosfreqz

    if sigma == 0:
        return 0.0
    sos = butter(ORDER, BAND_HZ, btype="bandpass", fs=FS_HZ, output="sos")
    f = np.linspace(BAND_HZ[0], BAND_HZ[1], 200_001)
    _, h = sosfreqz(sos, worN=f, fs=FS_HZ)
    return math.sqrt(np.trapezoid(2 * sigma ** 2 / FS_HZ * np.abs(h) ** 4 / (2 * np.pi * f) ** 4, f))


def run_case(duration_s, sigma, bias, drift, seed) -> dict:
    from optivib.sensors import integrate_displacement, integrate_time_domain, static_interval

    rng = np.random.default_rng(seed)
    t = np.arange(int(round(duration_s * FS_HZ))) / FS_HZ
    d, a = truth(t)
    meas = G + bias + drift * t / 60.0 + a + sigma * rng.standard_normal(t.size)
    t0 = time.perf_counter()
    static = static_interval(t, meas)
    t1 = time.perf_counter()
    fd = integrate_displacement(t, meas, BAND_HZ, order=ORDER, static=static)
    t2 = time.perf_counter()
    td = integrate_time_domain(t, meas, BAND_HZ, order=ORDER, static=static)
    t3 = time.perf_counter()
    ok = fd.valid
    last = int(np.flatnonzero(ok)[-1])
    out = {"seed": seed, "static_t0_s": static.t0_s, "static_t1_s": static.t1_s,
           "static_mean_error_m_s2": float(static.mean_m_s2 - (G + bias + drift * (static.t0_s + static.t1_s) / 120.0)),
           "static_s": t1 - t0}
    for name, r, dt in (("frequency", fd, t2 - t1), ("time", td, t3 - t2)):
        e = (r.disp_m - d)[ok]
        out[name] = {"final_mm": float(abs(r.disp_m[last] - d[last]) * 1e3), "max_mm": float(np.max(np.abs(e)) * 1e3),
                     "rms_mm": float(np.sqrt(np.mean(e ** 2)) * 1e3), "run_s": dt}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=3, help="noise seeds per case, medians reported (default 3)")
    ap.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    ap.add_argument("--json", type=Path, default=BENCH_DIR / "bench_imu_integration.json", help="output JSON")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error("--seeds: at least 1")

    t_all = time.perf_counter()
    results = []
    for duration in DURATIONS_S:
        for label, sigma, bias, drift in SCENARIOS:
            seeds = [args.seed + k for k in range(args.seeds)]
            t0 = time.perf_counter()
            runs = [run_case(duration, sigma, bias, drift, s) for s in seeds]
            med = {m: {k: float(np.median([r[m][k] for r in runs])) for k in ("final_mm", "max_mm", "rms_mm", "run_s")}
                   for m in ("frequency", "time")}
            results.append({"label": label, "duration_s": duration, "noise_m_s2": sigma, "bias_m_s2": bias,
                            "bias_drift_m_s2_per_min": drift, "noise_floor_rms_mm": noise_floor_m(sigma) * 1e3,
                            "median": med, "runs": runs})
            print(f"  {duration:.0f} s {label}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    elapsed = time.perf_counter() - t_all

    def mm(v):
        return f"{v:.3g}" if v < 1e3 else f"{v:.3e}"

    rows = []
    for r in results:
        f, td = r["median"]["frequency"], r["median"]["time"]
        rows.append([f"{r['duration_s'] / 60:.0f} min  {r['label']}", f"{r['noise_m_s2']:g}", f"{r['bias_m_s2']:g}",
                     f"{r['bias_drift_m_s2_per_min']:g}", mm(r["noise_floor_rms_mm"]),
                     mm(f["final_mm"]), mm(f["max_mm"]), mm(f["rms_mm"]),
                     mm(td["final_mm"]), mm(td["max_mm"]), mm(td["rms_mm"])])
    print(f"\nIMU double integration, {FS_HZ:g} Hz, band {BAND_HZ[0]:g}-{BAND_HZ[1]:g} Hz order {ORDER}, "
          f"vibration {', '.join(f'{f:g} Hz/{a * 1e3:g} mm' for f, a, _ in TONES)}; "
          f"at rest for the first {REST_S:g} s; median of {args.seeds} seeds")
    print("displacement error in mm on the frequency-domain result's valid samples (tapered 2 s ends excluded)")
    print(format_table(["record", "noise m/s2", "bias m/s2", "drift m/s2/min", "floor RMS",
                        "freq final", "freq max|e|", "freq RMS", "time final", "time max|e|", "time RMS"], rows))
    print("floor: RMS displacement of the band-passed white noise alone (no band-limited estimate does better).\n"
          "freq final: the last valid sample lies next to the tapered end, where the taper's leakage is largest\n"
          "  (~1.7 % of the 1.7 Hz tone = 0.034 mm here); inside, the error is the noise floor.\n"
          "time: v and d start from 0; the band-passed record does not integrate to 0 at its start (filter\n"
          "  start-up on a noisy first sample), so the error is a ramp, plus the wander of integrated noise.\n"
          f"total {elapsed:.0f} s")

    out = metadata("bench_imu_integration", dict(vars(args)))
    out.update(seeds={"noise": [args.seed + k for k in range(args.seeds)]},
               setup={"fs_hz": FS_HZ, "band_hz": BAND_HZ, "order": ORDER, "rest_s": REST_S, "onset_s": ONSET_S,
                      "tones": [{"f_hz": f, "amplitude_m": a, "phase_rad": p} for f, a, p in TONES],
                      "durations_s": DURATIONS_S,
                      "scenarios": [{"label": s[0], "noise_m_s2": s[1], "bias_m_s2": s[2],
                                     "bias_drift_m_s2_per_min": s[3]} for s in SCENARIOS]},
               elapsed_s=elapsed, results=results)
    write_json(args.json, out)
    print(f"wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
