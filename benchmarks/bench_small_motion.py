"""A small motion on the checkerboard: what its pixel locking does, what the tracker can see of it.

A motion of 0.15 px (:func:`optivib.synth._optics.small_motion`) never visits every sub-pixel phase, so the
record cannot measure its locking (:mod:`optivib.track._locking`); over it the locking is a scale error.
Per image model of the family (:data:`optivib.synth._optics.IMAGE_MODELS`) and anti-aliasing filter
(``auto``: the tracker's own, sized from the edges; or a fixed sigma, px), on the whole-pixel board of
``bench_accuracy.py --psf`` (every edge at one sub-pixel phase; ``--board-pitch 20.4`` spreads them): RMS/CRLB
and std(error/sigma) (:func:`optivib.evaluate._psf.psf_case`, 240 frames, pixel-locking correction on), the
reported estimate's scale error (the slope of its error against the true displacement), and the slope of
the difference of the tracker's two registrations (with and without the filter; ``auto`` only), which it
puts into sigma where the camera aliases (``pixel_locking.axes[].disagreement_per_px``).  x / y::

    .venv/bin/python benchmarks/bench_small_motion.py [--noise 2] [--prefilter auto --prefilter 1.5 ...]
                                                      [--model area+discrete0.7 ...] [--board-pitch 20.4]
                                                      [--positions 8] [--seeds 8]

``--positions N`` adds N random board positions (seeded): the benchmark's board sits at one set of sub-pixel
phases, and how much a small motion locks, and how much the two registrations disagree, depends on them.
``--seeds N`` pools N noise seeds per row (its RMS/CRLB then with its standard error): one seed's RMS over
240 frames is known to only ~5 %, too coarse to tell 1.21 from the goal of 1.2.

(~1.5 min for three filters, most of it rendering the defocus model; writes ``bench_small_motion.json``,
or ``bench_small_motion_board<pitch>.json``).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time

import numpy as np

from _common import BENCH_DIR, format_table, metadata, write_json


def _pair(a, scale: float = 1.0, fmt: str = "{:.2f}") -> str:
    return " / ".join("-" if not np.isfinite(v) else fmt.format(scale * v) for v in a)


def main(argv=None) -> int:
    from optivib.evaluate._psf import BOARD_CENTER_XY_PX, FPS_HZ, MOTIONS, _scene, psf_case
    from optivib.synth._optics import IMAGE_MODELS, clean_frames

    models = {m.name: m for m in IMAGE_MODELS}
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--noise", type=float, default=2.0, help="noise sigma, grey levels (default 2)")
    ap.add_argument("--prefilter", action="append", help="'auto' or a sigma, px (repeatable; default auto)")
    ap.add_argument("--model", action="append", choices=sorted(models), help="only this image model (repeatable)")
    ap.add_argument("--board-pitch", type=float, default=20.0, help="the board's square, px (default 20)")
    ap.add_argument("--positions", type=int, default=0,
                    help="also N random board positions within 0.5 px of (64, 64), seeded (default 0: the "
                         "benchmark's only); the edges' sub-pixel phases decide how much a small motion locks")
    ap.add_argument("--seed", type=int, default=0, help="seed of the noise (default 0)")
    ap.add_argument("--seeds", type=int, default=1,
                    help="pool N noise seeds from --seed on (default 1): one seed's RMS is known to ~5 %% "
                         "(240 frames), N seeds' to ~5/sqrt(N) %%, printed as +-")
    ap.add_argument("--json", default=None, help="output JSON (default benchmarks/bench_small_motion*.json)")
    args = ap.parse_args(argv)
    prefilters = []
    for p in args.prefilter or ["auto"]:
        try:
            prefilters.append(p if p == "auto" else float(p))
        except ValueError:
            ap.error(f"--prefilter {p!r}: expected 'auto' or a sigma in px")
    logging.disable(logging.WARNING)
    t0 = time.perf_counter()
    rows, cases, pooled = [], [], []
    rng = np.random.default_rng(12345)
    centres = [BOARD_CENTER_XY_PX] + [tuple(np.round(64.0 + rng.uniform(-0.5, 0.5, 2), 3))
                                      for _ in range(args.positions)]
    for centre in centres:
        scene, shape = _scene("checkerboard", 0, args.board_pitch, centre)
        for name in args.model or list(models):
            clean = clean_frames(scene, models[name], shape, MOTIONS["small"](240, FPS_HZ))  # once per model
            for pf in prefilters:
                runs = []
                for seed in range(args.seed, args.seed + max(args.seeds, 1)):
                    c = psf_case("checkerboard", models[name], "small", args.noise, seed=seed, clean=clean,
                                 board_pitch_px=args.board_pitch, tracker_kw={"prefilter_sigma_px": pf},
                                 board_center_xy_px=centre)
                    runs.append(c)
                    cases.append(dict(c.as_dict(), prefilter=pf, seed=seed, board_pitch_px=args.board_pitch,
                                      board_center_xy_px=[float(v) for v in centre]))
                # pooled over the seeds: the ratio's and the honesty's RMS (the bound is the same), the
                # standard error of the ratio from the seeds' spread
                ratio = np.sqrt(np.mean([c.ratio ** 2 for c in runs], axis=0))
                honesty = np.sqrt(np.mean([c.honesty ** 2 for c in runs], axis=0))
                ratio_s = _pair(ratio)
                if len(runs) > 1:
                    se = np.std([c.ratio for c in runs], axis=0, ddof=1) / np.sqrt(len(runs))
                    ratio_s += " +- " + _pair(se)
                    pooled.append(dict(model=name, prefilter=pf, board_center_xy_px=[float(v) for v in centre],
                                       seeds=len(runs), ratio=ratio.tolist(), ratio_se=se.tolist(),
                                       honesty=honesty.tolist()))
                rows.append([name, f"{centre[0]:.3f}, {centre[1]:.3f}", pf if pf == "auto" else f"{pf:g}",
                             ratio_s, _pair(honesty),
                             _pair(np.mean([c.scale_error for c in runs], axis=0), 100, "{:+.2f}"),
                             _pair(np.mean([c.disagreement_per_px for c in runs], axis=0), 100, "{:+.2f}")])
                print(f"  {name} at {centre} prefilter {pf}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    seeds = f", {args.seeds} seeds pooled" if args.seeds > 1 else ""
    print(f"\ncheckerboard, 0.15 px motion, noise {args.noise:g}, squares of {args.board_pitch:g} px{seeds}; x / y")
    print(format_table(["image model", "board centre px", "filter", "RMS/CRLB", "std(e/sigma)", "scale error %",
                        "registrations disagree %"], rows))
    out = metadata("bench_small_motion", {k: str(v) for k, v in vars(args).items()})
    out.update(elapsed_s=time.perf_counter() - t0, cases=cases)
    if pooled:
        out.update(pooled=pooled)
    path = args.json or BENCH_DIR / ("bench_small_motion.json" if args.board_pitch == 20.0
                                     else f"bench_small_motion_board{args.board_pitch:g}.json")
    write_json(path, out)
    print(f"wrote {path}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
