"""pyidi's LucasKanade on a ``.npy`` stack, timed: the peer of ``bench_throughput.py --case points``.

Run by ``bench_throughput.py`` in a subprocess with the interpreter of the venv that holds pyidi
(pyidi pulls ``opencv-contrib-python``, which clashes with optivib's ``opencv-python-headless`` in
one environment, so it lives in its own venv; this script imports neither optivib nor the
benchmark helpers).  Not part of the library or of the test suite.

What it does, all in this one process:

1. loads the whole stack into memory (``np.load``, not timed) and wraps it in
   ``pyidi.VideoReader(array, root=TMP)``;
2. JIT warm-up, not timed: ``LucasKanade`` on the first ``--warmup-frames`` frames with the same
   points and settings (numba compiles its kernel on the first call);
3. the timed run: a fresh ``LucasKanade(video)``, ``configure(...)``, ``set_points(...)`` and
   ``get_displacements(autosave=False)`` on the whole stack; the wall time of
   ``get_displacements`` alone is reported (it includes pyidi's own per-analysis work: the spline
   interpolation of the reference windows and its per-frame resume log in ``TMP/temp_file``).

Writes the displacements ``(n_points, n_frames, 2)`` in pyidi's ``(dy, dx)`` order (relative to
the reference frame 0, NaN where pyidi lost a point) to ``--out`` (``.npy``) and prints one JSON
line: times, versions and the configuration pyidi actually used.
"""

from __future__ import annotations

import argparse
import json
import platform
import shutil
import sys
import tempfile
import time
import warnings


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--npy", required=True, help="(n_frames, height, width) uint8 stack")
    ap.add_argument("--points-yx", required=True, help="JSON list of [row, col] integer points")
    ap.add_argument("--roi", type=int, default=21, help="roi_size (square, odd), px (default 21)")
    ap.add_argument("--warmup-frames", type=int, default=5, help="frames of the untimed JIT warm-up run")
    ap.add_argument("--out", required=True, help="output .npy of the displacements (n_points, n_frames, 2), (dy, dx)")
    args = ap.parse_args(argv)

    import numpy as np

    import pyidi

    points = np.asarray(json.loads(args.points_yx), dtype=np.int64)
    t0 = time.perf_counter()
    video_array = np.load(args.npy)  # in memory: pyidi reads numpy arrays
    load_s = time.perf_counter() - t0
    settings = dict(roi_size=(args.roi, args.roi), verbose=0, show_pbar=False)
    root = tempfile.mkdtemp(prefix="pyidi-bench-")
    caught = []

    def run(array):
        video = pyidi.VideoReader(array, root=root)
        lk = pyidi.LucasKanade(video)
        lk.configure(**settings)
        lk.set_points(points)
        with warnings.catch_warnings(record=True) as w:
            warnings.simplefilter("always")
            t = time.perf_counter()
            d = lk.get_displacements(autosave=False)
            dt = time.perf_counter() - t
        caught.extend(str(x.message).split("\n")[0] for x in w)
        return lk, np.array(d, dtype=np.float64), dt

    _, _, warm_s = run(video_array[: max(args.warmup_frames, 2)])
    lk, disp, seconds = run(video_array)
    np.save(args.out, disp)

    import numba
    import scipy

    config = {k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in
              ((k, getattr(lk, k, None)) for k in ("roi_size", "pad", "max_nfev", "tol", "int_order",
                                                   "processes", "reference_image", "frame_range",
                                                   "use_compiled_kernel"))}
    config["compiled_kernel_used"] = bool(lk._compiled_kernel_available())
    out = {"frames": int(video_array.shape[0]), "seconds": seconds, "warmup_s": warm_s,
           "warmup_frames": max(args.warmup_frames, 2), "load_s": load_s,
           "method": "pyidi.LucasKanade", "api": "VideoReader(array, root) / LucasKanade(video) / configure / "
                                                 "set_points / get_displacements(autosave=False)",
           "config": config, "n_points": int(len(points)),
           "failed_points": {int(k): v for k, v in getattr(lk, "failed_points", {}).items()},
           "warnings": sorted(set(caught)),
           "versions": {"pyidi": pyidi.__version__, "numba": numba.__version__, "numpy": np.__version__,
                        "scipy": scipy.__version__, "python": platform.python_version(),
                        "numba_threading_layer": _threading_layer(numba),
                        "numba_num_threads": int(numba.config.NUMBA_NUM_THREADS)}}
    shutil.rmtree(root, ignore_errors=True)
    print(json.dumps(out, default=str))
    return 0


def _threading_layer(numba) -> str:
    try:
        return numba.threading_layer()
    except ValueError:  # no parallel region ran
        return f"{numba.config.THREADING_LAYER} (not started)"


if __name__ == "__main__":
    sys.exit(main())
