"""Centre accuracy of circular targets: sub-pixel edges vs 1-px border pixels, against the Cramer-Rao bound.

For each image diameter (10, 20, 40 px) and noise sigma (1, 2, 4 grey
levels; 8-bit, contrast 150, optics blur 0.8 px) a dark disc on a light
plate is rendered exactly (:class:`optivib.synth.CircleTarget`) at
``--frames`` random sub-pixel positions (uniform over a pixel, so every
sub-pixel phase is seen), and found in every frame with
:func:`optivib.detect.find_circles`:

* ``subpixel``: Gauss-Helmert adjustment of sub-pixel edge points (default);
* ``pixel``: the same adjustment of the border pixels from ``findContours``
  (the paper's 1-px contour coordinates).

Columns, per variant (x and y pooled): ``RMS`` of the centre error, px;
``bias``: RMS over 8 sub-pixel phase bins of the mean error in each bin (a
coherent, pixel-locking error that averaging does not remove);
``RMS/CRLB``: the RMS divided by the Cramér-Rao bound of the rendered target
(whole image, gain and offset as nuisance parameters, quantisation variance
1/12 added; :func:`optivib.evaluate.crlb_translation`), target <= 1.2 at
sigma = 2 for sub-pixel edges; ``honesty``: std(error / reported sigma),
target 0.8-1.25; ``valid``: fraction of frames with a valid detection.

Run::

    python benchmarks/bench_circle_accuracy.py [--frames 300] [--quick]

prints the table and writes ``benchmarks/bench_circle_accuracy.json``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import BENCH_DIR, format_table, metadata, write_json  # noqa: E402

from optivib.detect import find_circles  # noqa: E402
from optivib.evaluate import crlb_translation  # noqa: E402
from optivib.synth import CircleTarget, Scene  # noqa: E402

CONTRAST = 150.0
LIGHT = 200.0
BLUR = 0.8


def _scene(diameter_px, noise, center, seed=0):
    size = int(np.ceil(2 * diameter_px + 24))
    tg = CircleTarget(center_xy_px=tuple(center), diameter_px=diameter_px, dark=LIGHT - CONTRAST, light=LIGHT,
                      plate_px=2 * diameter_px + 10)
    return Scene((size, size), (tg,), n_frames=1, background=LIGHT, blur_sigma_px=BLUR, noise_sigma=noise,
                 bit_depth=8, seed=seed)


def run_case(diameter_px: float, noise: float, n_frames: int, seed: int = 1):
    rng = np.random.default_rng([seed, int(diameter_px * 10), int(noise * 10)])
    size = int(np.ceil(2 * diameter_px + 24))
    centers = size / 2.0 + rng.uniform(-0.5, 0.5, (n_frames, 2))
    crlb = np.sqrt(np.mean([crlb_translation(_scene(diameter_px, noise, centers[k])) ** 2
                            for k in range(0, n_frames, max(1, n_frames // 8))], axis=0))
    crlb_px = float(np.sqrt(np.mean(crlb ** 2)))
    out = {}
    for variant, subpixel in (("subpixel", True), ("pixel", False)):
        err, sig, ok = [], [], 0
        for k in range(n_frames):
            img = _scene(diameter_px, noise, centers[k], seed=seed * 100003 + k).render(0)
            dets = [d for d in find_circles(img, subpixel=subpixel, max_center_sigma_px=np.inf) if d.valid]
            if len(dets) != 1:
                err.append([np.nan, np.nan])
                sig.append([np.nan, np.nan])
                continue
            ok += 1
            d = dets[0]
            err.append(d.center_xy_px - centers[k])
            sig.append(np.sqrt(np.diag(d.center_cov_px2)))
        e, s = np.asarray(err), np.asarray(sig)
        good = np.all(np.isfinite(e), axis=1)
        e, s, c = e[good], s[good], centers[good]
        phase = np.floor((c - np.floor(c + 0.5) + 0.5) * 8).astype(int).clip(0, 7)
        bias = [np.mean(e[phase[:, j] == b, j]) for j in range(2) for b in range(8) if np.any(phase[:, j] == b)]
        rms = float(np.sqrt(np.mean(e ** 2)))
        out[variant] = dict(rms_px=rms, rms_x_px=float(np.sqrt(np.mean(e[:, 0] ** 2))),
                            rms_y_px=float(np.sqrt(np.mean(e[:, 1] ** 2))),
                            bias_px=float(np.sqrt(np.mean(np.square(bias)))), rms_over_crlb=rms / crlb_px,
                            honesty=float(np.std(e / s)), median_sigma_px=float(np.median(s)),
                            valid=ok / n_frames)
    return crlb_px, out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--quick", action="store_true", help="one diameter and noise level, 100 frames")
    args = ap.parse_args(argv)
    diameters = (20.0,) if args.quick else (10.0, 20.0, 40.0)
    noises = (2.0,) if args.quick else (1.0, 2.0, 4.0)
    n = 100 if args.quick else args.frames
    t0 = time.perf_counter()
    rows, results = [], []
    for dia in diameters:
        for noise in noises:
            crlb, res = run_case(dia, noise, n)
            s, p = res["subpixel"], res["pixel"]
            rows.append([f"{dia:g}", f"{noise:g}", f"{crlb:.4f}",
                         f"{s['rms_px']:.4f}", f"{s['rms_over_crlb']:.2f}", f"{s['bias_px']:.4f}", f"{s['honesty']:.2f}",
                         f"{s['valid']:.2f}",
                         f"{p['rms_px']:.4f}", f"{p['rms_over_crlb']:.2f}", f"{p['bias_px']:.4f}", f"{p['honesty']:.2f}",
                         f"{p['valid']:.2f}"])
            results.append(dict(diameter_px=dia, noise_sigma=noise, crlb_px=crlb, **res))
            print(f"  diameter {dia:g} px, noise {noise:g}: done", file=sys.stderr)
    header = ["diam px", "noise", "CRLB px", "sub RMS", "sub /CRLB", "sub bias", "sub honesty", "sub valid",
              "pix RMS", "pix /CRLB", "pix bias", "pix honesty", "pix valid"]
    print(f"circle centre accuracy, {n} frames per case, contrast {CONTRAST:g}, blur {BLUR:g} px, 8-bit")
    print(format_table(header, rows))
    meta = metadata("bench_circle_accuracy.py", vars(args))
    meta["elapsed_s"] = time.perf_counter() - t0
    write_json(BENCH_DIR / "bench_circle_accuracy.json", {**meta, "results": results})


if __name__ == "__main__":
    main()
