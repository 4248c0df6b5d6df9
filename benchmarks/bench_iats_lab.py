"""Replay of Ehrhart & Lienhart's laboratory experiment (their Table 1) on rendered video.

A circular target on a linear stage is stepped over +-8 mm in 0.25 mm steps
(65 positions, with the zero position measured again at the start and the
end: 67), 100 frames at each, seen by a telescope camera of 1.963 "/px at
the paper's distances and target diameters.  Each frame is rendered exactly
(:class:`optivib.synth.CircleTarget`; dark disc on a light plate, contrast
``--contrast``, optics blur ``--blur`` px, Gaussian noise ``--noise`` grey
levels, 8-bit) and the whole recording goes through
:func:`optivib.track.track_circles` (detection, identity, Gauss-Helmert
adjustment with sub-pixel edges).  The stage moves along the image x axis.

The measured displacement (px) times the angular resolution is an angle
``beta``; the reference angle is ``atan(x_stage / d)``, and lengths are
``b = d tan(beta)`` (paper eq. 3).  Residuals are measured minus reference,
with their overall mean removed (the datum: the tracker's reference is the
first frame's own noisy centre).  As in the paper's Table 1: standard
deviation and maximum (signed, largest magnitude) of the residuals of the
100-frame averages per position, and of the single frames (6700), in
arcsec and mm.

The image model has no air turbulence, the paper's dominant error at these
ranges; ``--turbulence ARCSEC`` adds a random image shift per frame (white,
Gaussian) to show its effect.  The paper's values are printed beside ours.

Run::

    python benchmarks/bench_iats_lab.py [--frames 100] [--noise 2] [--turbulence 0]

prints the table, writes ``benchmarks/bench_iats_lab.json`` and the report
table ``benchmarks/bench_iats_lab.md`` (``bench_iats_lab_turbulence<X>.*`` with turbulence).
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

from optivib.io import Frame  # noqa: E402
from optivib.synth import CircleTarget, Scene  # noqa: E402
from optivib.track import track_circles  # noqa: E402

ARCSEC = math.pi / (180 * 3600)
ALPHA = 1.963  # arcsec/px

#: (distance m, diameter mm) -> the paper's (avg std ", avg max ", single std ", single max ")
PAPER = {
    (6.241, 1): (0.12, 0.38, 0.38, 1.89),
    (12.527, 1): (0.15, 0.38, 0.53, -1.92), (12.527, 2): (0.15, 0.51, 0.40, -1.67),
    (12.527, 5): (0.14, 0.34, 0.33, -1.54),
    (18.833, 1): (0.19, 0.46, 0.59, 2.10), (18.833, 2): (0.15, 0.54, 0.44, 1.90),
    (18.833, 5): (0.14, 0.46, 0.34, 1.94),
    (31.417, 2): (0.15, -0.46, 0.58, 2.10), (31.417, 5): (0.12, -0.38, 0.37, -2.00),
    (31.417, 10): (0.13, 0.29, 0.30, -1.51), (31.417, 15): (0.11, -0.29, 0.28, -1.18),
    (31.417, 20): (0.13, 0.32, 0.28, -1.24),
}


def stage_positions_mm() -> np.ndarray:
    steps = np.round(np.arange(-8.0, 8.0 + 1e-9, 0.25), 6)
    return np.concatenate([[0.0], steps, [0.0]])


def replay(distance_m: float, diameter_mm: float, *, frames_per_position: int, noise: float, contrast: float,
           blur: float, turbulence_arcsec: float, seed: int = 0) -> dict:
    px_per_rad = 1.0 / (ALPHA * ARCSEC)
    d_px = math.atan(diameter_mm / 1000.0 / distance_m) * px_per_rad
    pos_mm = stage_positions_mm()
    ref_rad = np.arctan(pos_mm / 1000.0 / distance_m)
    shift_px = ref_rad * px_per_rad
    plate = 2.0 * d_px + 10.0
    span = float(np.max(np.abs(shift_px)))
    w = int(math.ceil(2 * span + plate + 24))
    h = int(math.ceil(plate + 24))
    c0 = (w / 2.0 + 0.3, h / 2.0 - 0.2)
    light = 200.0
    rng = np.random.default_rng([seed, int(distance_m * 1000), int(diameter_mm * 10)])

    def scene_at(dx_px: float) -> Scene:
        tg = CircleTarget(center_xy_px=(c0[0] + dx_px, c0[1]), diameter_px=d_px, dark=light - contrast, light=light,
                          plate_px=plate)
        return Scene((h, w), (tg,), n_frames=1, background=light, blur_sigma_px=blur, noise_sigma=0.0, bit_depth=0)

    n = frames_per_position
    fps = 10.0

    def frames():
        k = 0
        for j, s in enumerate(shift_px):
            for i in range(n):
                # turbulence: a random image shift along the measured axis, rendered exactly
                dt = rng.normal(0.0, turbulence_arcsec) / ALPHA if turbulence_arcsec > 0 else 0.0
                clean = scene_at(s + dt).render_clean(0) if turbulence_arcsec > 0 else base[j]
                img = clean + rng.normal(0.0, noise, clean.shape)
                yield Frame(index=k, t_s=k / fps, image=np.clip(np.rint(img), 0, 255).astype(np.uint8))
                k += 1

    base = [] if turbulence_arcsec > 0 else [scene_at(s).render_clean(0) for s in shift_px]
    t0 = time.perf_counter()
    (tr,) = track_circles(frames(), min_diameter_px=min(6.0, 0.7 * d_px), max_center_sigma_px=np.inf,
                          search_px=max(4.0, 1.2 * float(np.max(np.abs(np.diff(shift_px)))) + 2.0))
    elapsed = time.perf_counter() - t0
    dx = tr.target_dxy_px[:, 0].reshape(len(pos_mm), n)
    valid = tr.target_valid.reshape(len(pos_mm), n)
    beta = dx * ALPHA * ARCSEC
    res_rad = np.where(valid, beta - ref_rad[:, None], np.nan)
    res_rad -= np.nanmean(res_rad)
    res_arcsec = res_rad / ARCSEC
    res_mm = np.where(valid, distance_m * (np.tan(beta) - np.tan(ref_rad)[:, None]) * 1000.0, np.nan)
    res_mm -= np.nanmean(res_mm)
    avg_arcsec = np.nanmean(res_arcsec, axis=1)
    avg_mm = np.nanmean(res_mm, axis=1)

    def smax(a):
        a = a[np.isfinite(a)]
        return float(a[np.argmax(np.abs(a))]) if a.size else float("nan")

    return dict(distance_m=distance_m, diameter_mm=diameter_mm, diameter_px=d_px, n_positions=len(pos_mm),
                frames=int(valid.size), valid=float(valid.mean()),
                avg_std_arcsec=float(np.nanstd(avg_arcsec)), avg_std_mm=float(np.nanstd(avg_mm)),
                avg_max_arcsec=smax(avg_arcsec), avg_max_mm=smax(avg_mm),
                single_std_arcsec=float(np.nanstd(res_arcsec)), single_std_mm=float(np.nanstd(res_mm)),
                single_max_arcsec=smax(res_arcsec.ravel()), single_max_mm=smax(res_mm.ravel()),
                median_sigma_arcsec=float(np.nanmedian(tr.target_sigma_px)) * ALPHA, track_s=elapsed)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=100, help="frames per stage position")
    ap.add_argument("--noise", type=float, default=2.0, help="image noise, grey levels")
    ap.add_argument("--contrast", type=float, default=150.0)
    ap.add_argument("--blur", type=float, default=0.8, help="optics blur sigma, px")
    ap.add_argument("--turbulence", type=float, default=0.0, help="random image motion per frame, arcsec (x only)")
    ap.add_argument("--quick", action="store_true", help="20 frames per position, three cases")
    args = ap.parse_args(argv)
    cases = list(PAPER)
    n = args.frames
    if args.quick:
        cases, n = [(6.241, 1), (18.833, 2), (31.417, 10)], 20
    t0 = time.perf_counter()
    results = []
    for d, dia in cases:
        r = replay(d, dia, frames_per_position=n, noise=args.noise, contrast=args.contrast, blur=args.blur,
                   turbulence_arcsec=args.turbulence)
        results.append(r)
        print(f"  d = {d} m, diameter {dia} mm ({r['diameter_px']:.1f} px): {r['track_s']:.1f} s", file=sys.stderr)
    header = ["d m", "diam mm", "diam px", "avg std \"", "avg std mm", "avg max \"", "avg max mm", "single std \"",
              "single std mm", "single max \"", "single max mm", "valid", "paper avg std \"", "paper single std \""]
    rows = []
    for r in results:
        p = PAPER[(r["distance_m"], r["diameter_mm"])]
        rows.append([f"{r['distance_m']:.3f}", f"{r['diameter_mm']:g}", f"{r['diameter_px']:.1f}",
                     f"{r['avg_std_arcsec']:.3f}", f"{r['avg_std_mm']:.4f}", f"{r['avg_max_arcsec']:.3f}",
                     f"{r['avg_max_mm']:.4f}", f"{r['single_std_arcsec']:.3f}", f"{r['single_std_mm']:.4f}",
                     f"{r['single_max_arcsec']:.3f}", f"{r['single_max_mm']:.4f}", f"{r['valid']:.3f}",
                     f"{p[0]:.2f}", f"{p[2]:.2f}"])
    title = (f"IATS lab replay: {ALPHA}\"/px, {n} frames x 67 positions, noise {args.noise:g}, contrast "
             f"{args.contrast:g}, blur {args.blur:g} px, turbulence {args.turbulence:g}\"")
    table = format_table(header, rows)
    print(title)
    print(table)
    meta = metadata("bench_iats_lab.py", vars(args))
    meta["elapsed_s"] = time.perf_counter() - t0
    stem = "bench_iats_lab" + (f"_turbulence{args.turbulence:g}" if args.turbulence > 0 else "")
    write_json(BENCH_DIR / f"{stem}.json", {**meta, "results": results})
    md = ["# IATS laboratory replay (Ehrhart & Lienhart, Table 1 structure)", "", title, "",
          "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    md += ["| " + " | ".join(r) + " |" for r in rows]
    (BENCH_DIR / f"{stem}.md").write_text("\n".join(md) + "\n")


if __name__ == "__main__":
    main()
