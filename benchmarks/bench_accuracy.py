"""Sub-pixel accuracy of the checkerboard tracker against ground truth and the Cramer-Rao bound.

For noise sigma = 0, 1, 2, 4 grey levels, renders (exactly anti-aliased,
:mod:`optivib.synth`) a sharp 4x4-square checkerboard (20 px squares,
optical blur sigma 0.7 px) moving by a known sub-pixel 2-D trajectory:

* ``sin``: sinusoids of 0.45 / 0.35 px amplitude at 2.0 / 3.236 Hz
  (incommensurate; 60 frames/s);
* ``ramp``: a slow linear drift of 1.25 / 1.10 px over the recording, which
  passes through every sub-pixel phase (shows pixel-locking bias, if any).

Each variant is 8-bit (noise + rounding); for sigma = 0 also a float64,
unquantised variant, because 8-bit quantisation of a noise-free,
axis-aligned target is itself an error - coherent (the same for the same
sub-pixel phase), not random.

The marker is tracked with :func:`optivib.track.track_checkerboard` and
compared, per axis, with the ground truth ``Scene.target_xy_px()``:

* ``raw RMS``: RMS of (tracked position - true position).  The tracked
  position is the reference position (centroid of the corners found in
  frame 0) plus the displacement measured against the reference template;
  both carry a constant error of their own (the *datum*), so a constant
  offset is expected and is not a tracking error of the later frames.
* ``offset``: mean error (= the datum);
* ``RMS about mean``: standard deviation of the error - the per-frame
  measurement noise;
* ``CRLB``: Cramer-Rao bound of the target's translation for the rendered
  target, whole frame, gain and offset as nuisance parameters
  (:func:`optivib.evaluate.crlb_translation`, which adds the quantisation
  variance 1/12 for 8-bit); RMS over 16 frames spread over the recording.
  A diagnostic table also gives the bound for the tracker's own window;
* ``RMS/CRLB``: RMS about mean divided by the CRLB (target <= 1.2);
* ``sigma honesty``: std of the error / RMS of the reported sigma, per axis
  (target 0.8 - 1.25);
* ``valid``: fraction of frames with a valid target sample.

For reference, the same frames go through OpenCV:

* ``LK``: ``cv2.calcOpticalFlowPyrLK`` of the 9 inner corners (from
  ``findChessboardCorners`` + ``cornerSubPix`` in frame 0) from frame 0 to
  frame k, winSize 21, maxLevel 3; target = mean of the 9.  Run with OpenCV's
  default termination criteria (30 iterations / 0.01 px) and with tight ones
  (100 / 1e-4 px).  8-bit only (LK takes 8-bit images).
* ``ECC``: ``cv2.findTransformECC`` (MOTION_TRANSLATION, default Gaussian
  pre-filter of 5 px, 100 iterations / 1e-6) of the frame-0 target crop
  (board + half a square) registered into frame k.

Run::

    /tmp/venv/bin/python benchmarks/bench_accuracy.py [--frames 400] [--seed 0]

``--psf``: the camera table instead - image model (:data:`optivib.synth._optics.IMAGE_MODELS`: Gaussian
optics, sharpening, anisotropic blur, a discrete kernel after pixel integration, fill factors 100/50/25 %,
defocus, Bayer + demosaicing, JPEG, H.264) x tracker (checkerboard, circle, 3 x 3 points) x motion
(``large``: several pixels, every sub-pixel phase; ``small``: 0.15 px) x noise sigma 1/2/4, each
without (``before``) and with (``after``) the record's pixel-locking correction
(:func:`optivib.evaluate._psf.psf_case`, 240 frames).  RMS/CRLB is against the bound of *that* image
model; goals at noise 2: RMS <= 1.5 x CRLB (1.2 x for band-limited models), std(error/sigma) in
0.8-1.25.  Writes ``benchmarks/bench_accuracy_psf.json``::

    python benchmarks/bench_accuracy.py --psf [--frames 240] [--tracker checkerboard] [--model gauss0.7]

``--board-pitch 20.4``: the checkerboard with squares of 20.4 px instead of 20, whose edges spread over
the sub-pixel phases as a real board's do (writes ``bench_accuracy_psf_board20.4.json``).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import BENCH_DIR, format_table, metadata, write_json  # noqa: E402

NOISE_SIGMAS = (0.0, 1.0, 2.0, 4.0)
TARGET_RATIO_CRLB = 1.2
TARGET_HONESTY = (0.8, 1.25)
IMAGE_SHAPE = (192, 192)
CENTER_XY_PX = (96.37, 95.71)   # not on a pixel centre or edge
SQUARE_PX = 20.0
BLUR_SIGMA_PX = 0.7
FPS_HZ = 60.0
N_CRLB_FRAMES = 16


# ---------------------------------------------------------------------------
# scenes
# ---------------------------------------------------------------------------

def ramp(total_xy_px, duration_s: float):
    """Linear drift from 0 to ``total_xy_px`` over ``duration_s``."""
    v = np.asarray(total_xy_px, float) / duration_s

    def traj(t_s):
        return np.asarray(t_s, float)[:, None] * v[None, :]

    return traj


def make_scene(trajectory: str, noise_sigma: float, bit_depth: int, n_frames: int, seed: int):
    from optivib.synth import CheckerboardTarget, Scene, sinusoid

    if trajectory == "sin":
        traj = sinusoid(amplitude_px=(0.45, 0.35), f_hz=(2.0, 2.0 * (1 + 5 ** 0.5) / 2), phase_rad=(0.3, 1.1))
    elif trajectory == "ramp":
        traj = ramp((1.25, 1.10), n_frames / FPS_HZ)
    else:
        raise ValueError(trajectory)
    target = CheckerboardTarget(center_xy_px=CENTER_XY_PX, squares=(4, 4), square_px=SQUARE_PX, trajectory=traj)
    return Scene(image_shape=IMAGE_SHAPE, targets=(target,), n_frames=n_frames, fps_hz=FPS_HZ,
                 blur_sigma_px=BLUR_SIGMA_PX, noise_sigma=noise_sigma, bit_depth=bit_depth, seed=seed)


def variants():
    """(label, trajectory, noise sigma, bit depth) of every case, in table order."""
    out = []
    for s in NOISE_SIGMAS:
        depths = (0, 8) if s == 0 else (8,)
        for traj in ("sin", "ramp"):
            for d in depths:
                out.append((f"s={s:g} {'float' if d == 0 else '8-bit'} {traj}", traj, s, d))
    return out


# ---------------------------------------------------------------------------
# Cramer-Rao bound
# ---------------------------------------------------------------------------

def tracker_window_roi(tracks) -> tuple[int, int, int, int]:
    """(x, y, w, h) of the pixels the tracker registers for the whole target, in frame 0 (from its settings)."""
    x, y, w, h = tracks.settings["target_window_xywh_px"]
    return (int(x), int(y), int(w), int(h))


def crlb_px(scene, noise_sigma: float, roi=None) -> np.ndarray:
    """CRLB (x, y) of the target translation, px, RMS over ``N_CRLB_FRAMES`` frames spread over the recording.

    :func:`optivib.evaluate.crlb_translation` adds the quantisation variance
    1/12 itself for 8-bit scenes, so the additive noise sigma is passed as is.
    """
    from optivib.evaluate import crlb_translation

    ks = np.unique(np.linspace(0, scene.n_frames - 1, N_CRLB_FRAMES).round().astype(int))
    v = np.array([np.asarray(crlb_translation(scene, target=0, frame=int(k), noise_sigma=noise_sigma, roi=roi),
                             float) ** 2 for k in ks])
    return np.sqrt(v.mean(axis=0))


# ---------------------------------------------------------------------------
# OpenCV references
# ---------------------------------------------------------------------------

def opencv_corners(img0: np.ndarray):
    """Inner corners of the 3x3 board in frame 0: findChessboardCorners + cornerSubPix, (9, 1, 2) float32."""
    import cv2

    img8 = img0 if img0.dtype == np.uint8 else np.clip(np.rint(img0), 0, 255).astype(np.uint8)
    ok, c = cv2.findChessboardCorners(img8, (3, 3), flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        raise RuntimeError("findChessboardCorners: board not found in frame 0")
    src = img0 if img0.dtype == np.uint8 else img0.astype(np.float32)
    c = cv2.cornerSubPix(src, c.astype(np.float32), (5, 5), (-1, -1),
                         (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4))
    return c.reshape(-1, 1, 2).astype(np.float32)


def track_lk(images: list, corners0, criteria) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    img0 = images[0]
    xy = np.full((len(images), 2), np.nan)
    valid = np.zeros(len(images), bool)
    for k, im in enumerate(images):
        p, st, _ = cv2.calcOpticalFlowPyrLK(img0, im, corners0, None, winSize=(21, 21), maxLevel=3,
                                            criteria=criteria)
        if st is not None and st.all():
            xy[k] = p.reshape(-1, 2).mean(axis=0)
            valid[k] = True
    return xy, valid


def track_ecc(images: list, corners0) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    c = corners0.reshape(-1, 2).astype(float)
    center0 = c.mean(axis=0)
    half = int(np.ceil(2.5 * SQUARE_PX))  # board (2 squares either side of the centre) + half a square
    x0, y0 = int(np.rint(center0[0])) - half, int(np.rint(center0[1])) - half
    tpl = np.ascontiguousarray(images[0][y0:y0 + 2 * half + 1, x0:x0 + 2 * half + 1], dtype=np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-6)
    xy = np.full((len(images), 2), np.nan)
    valid = np.zeros(len(images), bool)
    for k, im in enumerate(images):
        warp = np.array([[1, 0, x0], [0, 1, y0]], dtype=np.float32)
        try:
            _, warp = cv2.findTransformECC(tpl, np.ascontiguousarray(im, dtype=np.float32), warp,
                                           cv2.MOTION_TRANSLATION, criteria, None, 5)
        except cv2.error:
            continue
        xy[k] = center0 + (warp[:, 2].astype(float) - (x0, y0))  # template pixel x sits at x + t in frame k
        valid[k] = True
    return xy, valid


# ---------------------------------------------------------------------------
# statistics
# ---------------------------------------------------------------------------

def error_stats(xy: np.ndarray, valid: np.ndarray, truth: np.ndarray) -> dict:
    e = (xy - truth)[valid]
    if e.shape[0] < 2:
        nan2 = np.full(2, np.nan)
        return {"valid_fraction": float(valid.mean()), "rms_raw_px": nan2, "offset_px": nan2,
                "rms_about_mean_px": nan2, "max_abs_about_mean_px": nan2}
    return {"valid_fraction": float(valid.mean()),
            "rms_raw_px": np.sqrt((e ** 2).mean(axis=0)),
            "offset_px": e.mean(axis=0),
            "rms_about_mean_px": e.std(axis=0),
            "max_abs_about_mean_px": np.abs(e - e.mean(axis=0)).max(axis=0)}


def run_variant(label, traj, s, depth, n_frames, seed) -> dict:
    import cv2

    from optivib.track import track_checkerboard

    scene = make_scene(traj, s, depth, n_frames, seed)
    truth = scene.target_xy_px()
    t0 = time.perf_counter()
    tracks = track_checkerboard(scene.frames(), (3, 3))
    t_track = time.perf_counter() - t0
    v = tracks.target_valid
    st = error_stats(tracks.target_xy_px, v, truth)
    e = (tracks.target_xy_px - truth)[v]
    sig_axis = np.sqrt(np.stack([tracks.target_cov_px2[v, 0, 0], tracks.target_cov_px2[v, 1, 1]], axis=1))
    st["reported_sigma_rms_px"] = np.sqrt((sig_axis ** 2).mean(axis=0))
    st["sigma_honesty"] = e.std(axis=0) / st["reported_sigma_rms_px"]
    st["datum_ref_minus_truth0_px"] = tracks.target_ref_xy_px - truth[0]
    st["frame0_dxy_px"] = tracks.target_dxy_px[0]
    st["track_s"] = t_track
    st["prefilter_sigma_px"] = tracks.settings.get("prefilter_sigma_px")
    st["tracker_settings"] = tracks.settings
    crlb = crlb_px(scene, s)
    st["crlb_px"] = crlb
    st["tracker_window_roi"] = roi = tracker_window_roi(tracks)
    st["crlb_window_px"] = crlb_win = crlb_px(scene, s, roi=roi)
    with np.errstate(divide="ignore", invalid="ignore"):
        st["ratio_rms_crlb"] = np.where(crlb > 0, st["rms_about_mean_px"] / crlb, np.nan)
        st["ratio_rms_crlb_window"] = np.where(crlb_win > 0, st["rms_about_mean_px"] / crlb_win, np.nan)

    images = [scene.render(k) for k in range(n_frames)]
    refs = {}
    corners0 = opencv_corners(images[0])
    if depth == 8:
        for name, crit in (("LK (default 30/0.01)", (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)),
                           ("LK (tight 100/1e-4)", (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 100, 1e-4))):
            t0 = time.perf_counter()
            xy, ok = track_lk(images, corners0, crit)
            refs[name] = {**error_stats(xy, ok, truth), "time_s": time.perf_counter() - t0}
    t0 = time.perf_counter()
    xy, ok = track_ecc(images, corners0)
    refs["ECC"] = {**error_stats(xy, ok, truth), "time_s": time.perf_counter() - t0}
    for r in refs.values():
        with np.errstate(divide="ignore", invalid="ignore"):
            r["ratio_rms_crlb"] = np.where(crlb > 0, r["rms_about_mean_px"] / crlb, np.nan)
    return {"label": label, "trajectory": traj, "noise_sigma": s, "bit_depth": depth, "optivib": st,
            "opencv": refs}


# ---------------------------------------------------------------------------
# output
# ---------------------------------------------------------------------------

def mpx(a, fmt="{:.2f}") -> str:
    a = np.asarray(a, float) * 1e3
    return "/".join("n/a" if not np.isfinite(v) else fmt.format(v) for v in a)


def ratio(a, fmt="{:.2f}") -> str:
    a = np.asarray(a, float)
    return "/".join("n/a" if not np.isfinite(v) else fmt.format(v) for v in a)


def verdict_crlb(r) -> str:
    r = np.asarray(r, float)
    if not np.isfinite(r).any():
        return ""
    return "ok" if np.nanmax(r) <= TARGET_RATIO_CRLB else "HIGH"


def verdict_honesty(h) -> str:
    h = np.asarray(h, float)
    lo, hi = TARGET_HONESTY
    return "ok" if ((h >= lo) & (h <= hi)).all() else "OFF"


PSF_NOISE = (1.0, 2.0, 4.0)
PSF_GOAL = {"ratio": 1.5, "ratio_band_limited": 1.2, "honesty": TARGET_HONESTY}


def psf_main(args) -> int:
    from optivib.evaluate._psf import MOTIONS, TRACKERS, _scene, psf_case
    from optivib.synth._optics import IMAGE_MODELS, clean_frames

    n = args.frames or 240
    models = [m for m in IMAGE_MODELS if not args.model or m.name in args.model]
    trackers = args.tracker or list(TRACKERS)
    t_all = time.perf_counter()
    results, rows = [], []
    for tracker in trackers:
        pitch = {"board_pitch_px": args.board_pitch} if tracker == "checkerboard" else {}
        scene, shape = _scene(tracker, args.seed, args.board_pitch)
        for model in models:
            for motion in MOTIONS:
                t0 = time.perf_counter()
                clean = clean_frames(scene, model, shape, MOTIONS[motion](n, 60.0))
                cells = []
                for s in PSF_NOISE:
                    pair = [psf_case(tracker, model, motion, s, n_frames=n, seed=args.seed, clean=clean,
                                     correct_locking=c, board_pitch_px=args.board_pitch) for c in (False, True)]
                    results.extend(dict(c.as_dict(), corrected=k == 1, **pitch) for k, c in enumerate(pair))
                    b, a = pair
                    if s == 2.0:
                        a2 = a  # the goals are at noise 2
                    cells.append(f"{np.max(b.ratio):.2f}>{np.max(a.ratio):.2f}")
                    cells.append(f"{_worst(b.honesty):.2f}>{_worst(a.honesty):.2f}")
                goal = PSF_GOAL["ratio_band_limited"] if model.band_limited else PSF_GOAL["ratio"]
                ok = (max(a2.ratio) <= goal and all(TARGET_HONESTY[0] <= h <= TARGET_HONESTY[1]
                                                    for h in a2.honesty))
                rows.append([model.name, tracker, motion, *cells, f"{goal:g}", "ok" if ok else "MISS"])
                print(f"  {model.name} {tracker} {motion}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    elapsed = time.perf_counter() - t_all
    head = ["model", "tracker", "motion"]
    for s in PSF_NOISE:
        head += [f"RMS/CRLB s={s:g}", f"honesty s={s:g}"]
    print(f"\naccuracy across image models, {n} frames, before > after the pixel-locking correction "
          "(worst axis; honesty: the axis farthest from 1)")
    print(format_table(head + ["goal s=2", "s=2"], rows))
    out = metadata("bench_accuracy --psf", {k: v for k, v in vars(args).items() if k != "json"})
    out.update(goals=PSF_GOAL, noise_sigmas=PSF_NOISE, elapsed_s=elapsed, results=results,
               models=[dict(vars(m)) for m in models])
    default = BENCH_DIR / ("bench_accuracy_psf.json" if args.board_pitch == SQUARE_PX
                           else f"bench_accuracy_psf_board{args.board_pitch:g}.json")
    path = args.json if args.json != BENCH_DIR / "bench_accuracy.json" else default
    write_json(path, out)
    print(f"wrote {path} ({elapsed:.0f} s)", file=sys.stderr)
    return 0


def _worst(h) -> float:
    h = np.asarray(h, float)
    return float(h[np.argmax(np.abs(np.log(h)))])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--psf", action="store_true", help="the table across camera image models instead")
    ap.add_argument("--tracker", action="append", help="--psf: only this tracker (repeatable)")
    ap.add_argument("--model", action="append", help="--psf: only this image model (repeatable)")
    ap.add_argument("--frames", type=int, default=None, help="frames per recording (default 400; --psf 240)")
    ap.add_argument("--board-pitch", type=float, default=SQUARE_PX,
                    help="--psf: the checkerboard's square, px (default 20: every edge at one sub-pixel phase, "
                         "the worst case; 20.4 spreads them over the pixel; writes "
                         "bench_accuracy_psf_board<pitch>.json)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the noise (default 0)")
    ap.add_argument("--json", type=Path, default=BENCH_DIR / "bench_accuracy.json", help="output JSON")
    args = ap.parse_args(argv)
    if args.psf:
        return psf_main(args)
    args.frames = args.frames or 400
    if args.frames < 40:
        ap.error("--frames: at least 40 (the tracker averages 30 frames into its template)")

    t_all = time.perf_counter()
    results = []
    for label, traj, s, depth in variants():
        t0 = time.perf_counter()
        results.append(run_variant(label, traj, s, depth, args.frames, args.seed))
        print(f"  {label}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    elapsed = time.perf_counter() - t_all

    rows = []
    for r in results:
        o = r["optivib"]
        rows.append([r["label"], f"{o['valid_fraction']:.3f}", mpx(o["rms_raw_px"]), mpx(o["offset_px"]),
                     mpx(o["rms_about_mean_px"]), mpx(o["crlb_px"]), ratio(o["ratio_rms_crlb"]),
                     verdict_crlb(o["ratio_rms_crlb"]), ratio(o["sigma_honesty"]),
                     verdict_honesty(o["sigma_honesty"])])
    print(f"\noptivib track_checkerboard accuracy: 4x4 squares of {SQUARE_PX:g} px, blur {BLUR_SIGMA_PX} px, "
          f"{IMAGE_SHAPE[1]}x{IMAGE_SHAPE[0]}, {args.frames} frames, seed {args.seed}")
    print("errors per axis x/y in millipixels (1 mpx = 0.001 px); all valid frames (incl. the 30 template frames)")
    print(format_table(["variant", "valid", "raw RMS", "offset", "RMS about mean", "CRLB", "RMS/CRLB",
                        f"<= {TARGET_RATIO_CRLB}", "sigma honesty", f"{TARGET_HONESTY[0]}-{TARGET_HONESTY[1]}"],
                       rows))
    print("offset: the datum - tracked positions are reference position (corner centroid found in frame 0) +\n"
          "  displacement relative to the reference template, so a constant offset equal to the reference's own\n"
          "  error is expected; 'RMS about mean' is the per-frame measurement noise and is what RMS/CRLB uses.\n"
          "CRLB: noise variance sigma^2 + 1/12 for 8-bit (quantisation as uniform noise; for sigma=0 8-bit the\n"
          "  quantisation error is coherent, not random, so that row is indicative only); float sigma=0: bound 0.\n"
          "sigma honesty: std of the error / RMS of the reported per-axis sigma.")
    diag = [[r["label"], mpx(r["optivib"]["datum_ref_minus_truth0_px"]),
             mpx(-np.asarray(r["optivib"]["frame0_dxy_px"])), mpx(r["optivib"]["reported_sigma_rms_px"], "{:.3f}"),
             mpx(r["optivib"]["crlb_window_px"]), ratio(r["optivib"]["ratio_rms_crlb_window"]),
             f"{r['optivib']['prefilter_sigma_px']:.3f}", f"{r['optivib']['track_s']:.1f}"]
            for r in results]
    print("\ndiagnostics (mpx, x/y): the offset split into the corner centroid of frame 0 - truth and -(the\n"
          "displacement measured for frame 0); the CRLB using only the pixels of the tracker's target window\n"
          "(inner-corner box + a margin, tracker_window_roi in the JSON); the tracker's\n"
          "anti-aliasing prefilter sigma and run time")
    print(format_table(["variant", "ref centroid - truth0", "-dxy(frame 0)", "reported sigma RMS",
                        "CRLB window", "RMS/CRLB window", "prefilter px", "track s"], diag))

    ref_rows = []
    for r in results:
        o = r["optivib"]
        ref_rows.append([r["label"], "optivib", f"{o['valid_fraction']:.3f}", mpx(o["rms_raw_px"]),
                         mpx(o["rms_about_mean_px"]), mpx(o["max_abs_about_mean_px"]), ratio(o["ratio_rms_crlb"])])
        for name, c in r["opencv"].items():
            ref_rows.append(["", name, f"{c['valid_fraction']:.3f}", mpx(c["rms_raw_px"]),
                             mpx(c["rms_about_mean_px"]), mpx(c["max_abs_about_mean_px"]), ratio(c["ratio_rms_crlb"])])
    print("\nreference: OpenCV on the same frames (mpx, x/y)")
    print(format_table(["variant", "method", "valid", "raw RMS", "RMS about mean", "max |err - mean|", "RMS/CRLB"],
                       ref_rows, align="llrrrrr"))
    print(f"\nCRLB: optivib.evaluate.crlb_translation (whole frame; 'window': only the tracker's target window); "
          f"total {elapsed:.0f} s")

    out = metadata("bench_accuracy", {k: v for k, v in vars(args).items()})
    out.update(seeds={"noise": args.seed},
               setup={"image_shape": IMAGE_SHAPE, "center_xy_px": CENTER_XY_PX, "square_px": SQUARE_PX,
                      "squares": [4, 4], "blur_sigma_px": BLUR_SIGMA_PX, "fps_hz": FPS_HZ,
                      "sin": {"amplitude_px": [0.45, 0.35], "f_hz": [2.0, 2.0 * (1 + 5 ** 0.5) / 2],
                              "phase_rad": [0.3, 1.1]},
                      "ramp": {"total_px": [1.25, 1.10]}, "n_crlb_frames": N_CRLB_FRAMES},
               targets={"rms_over_crlb_max": TARGET_RATIO_CRLB, "sigma_honesty": TARGET_HONESTY},
               elapsed_s=elapsed, results=results)
    write_json(args.json, out)
    print(f"wrote {args.json}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
