"""The checkerboard's anti-aliasing filter: its rise for sharp edges, scaled by the edges' phase coherence or not.

The filter aims at a total edge blur of 1 px plus 1.2 px per px of measured edge sigma below 0.65 px (at
most 1.4 px); :func:`optivib.track._checkerboard._blur_target_px` scales that rise by the edges' phase
coherence, since only edges at one sub-pixel phase add their locking up.  This compares the two rules
(``unscaled``: coherence taken as 1, the rule before) on boards whose pitch spreads the edges over the
phases, with optics sharper than the image-model family's (Gaussian 0.3 / 0.45 px, a 50 % fill factor with
0.3 px): the family's own 20.4 px board is in ``bench_accuracy.py --psf --board-pitch 20.4``.  RMS/CRLB and
std(error/sigma), x / y, noise 2, 240 frames, pixel-locking correction on::

    .venv/bin/python benchmarks/bench_prefilter_rule.py [--pitch 20.2 --pitch 19.7 ...] [--noise 2]

(~3 min; writes ``bench_prefilter_rule.json``).
"""

from __future__ import annotations

import argparse
import logging
import sys
import time

from _common import BENCH_DIR, format_table, metadata, write_json


def main(argv=None) -> int:
    import optivib.track._checkerboard as cb
    from optivib.evaluate._psf import FPS_HZ, MOTIONS, _scene, psf_case
    from optivib.synth._optics import ImageModel, clean_frames

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pitch", type=float, action="append", help="board squares, px (repeatable; default 20.2, "
                                                                   "20.4, 19.7)")
    ap.add_argument("--noise", type=float, default=2.0, help="noise sigma, grey levels (default 2)")
    ap.add_argument("--json", default=str(BENCH_DIR / "bench_prefilter_rule.json"), help="output JSON")
    args = ap.parse_args(argv)
    logging.disable(logging.WARNING)
    models = [ImageModel("gauss0.3", blur_sigma_xy_px=(0.3, 0.3)),
              ImageModel("gauss0.45", blur_sigma_xy_px=(0.45, 0.45)),
              ImageModel("fill50+gauss0.3", blur_sigma_xy_px=(0.3, 0.3), fill_factor=0.5)]
    scaled = cb._blur_target_px
    rules = {"unscaled": lambda edge_sigma_px, coherence=None: scaled(edge_sigma_px, (1.0, 1.0)), "scaled": scaled}
    t0 = time.perf_counter()
    rows, cases = [], []
    try:
        for pitch in args.pitch or [20.2, 20.4, 19.7]:
            scene, shape = _scene("checkerboard", 0, pitch)
            for model in models:
                for motion in MOTIONS:
                    clean = clean_frames(scene, model, shape, MOTIONS[motion](240, FPS_HZ))
                    row = [f"{pitch:g}", model.name, motion]
                    for name, rule in rules.items():
                        cb._blur_target_px = rule
                        c = psf_case("checkerboard", model, motion, args.noise, clean=clean, board_pitch_px=pitch)
                        cases.append(dict(c.as_dict(), rule=name, board_pitch_px=pitch))
                        row += [" / ".join(f"{v:.2f}" for v in c.ratio), " / ".join(f"{v:.2f}" for v in c.honesty)]
                    rows.append(row)
                    print(f"  {pitch:g} {model.name} {motion}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    finally:
        cb._blur_target_px = scaled
    print(f"\ncheckerboard, noise {args.noise:g}: the filter's rise unscaled (before) and scaled by the edges' "
          "phase coherence; x / y")
    print(format_table(["pitch px", "image model", "motion", "unscaled RMS/CRLB", "std(e/sigma)",
                        "scaled RMS/CRLB", "std(e/sigma)"], rows))
    out = metadata("bench_prefilter_rule", {k: str(v) for k, v in vars(args).items()})
    out.update(elapsed_s=time.perf_counter() - t0, cases=cases)
    write_json(args.json, out)
    print(f"wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
