"""Ground truth and recordings of a synthetic :class:`~optivib.synth.Scene` on disk.

* :func:`write_ground_truth` writes the true target trajectory as a CSV in
  the schema of the tracker's ``targets.csv`` (so the two files can be
  compared column by column, e.g. by :func:`optivib.evaluate.compare_to_truth`);
* :func:`write_video` encodes the scene into a real video file with PyAV, so
  the decode path of :func:`optivib.io.open_video` is exercised;
* :func:`write_npy` stores it as an ``(n_frames, height, width)`` ``.npy``
  stack.

Every file is written under a temporary name and renamed when complete, so a
reader never sees a half-written file.
"""

from __future__ import annotations

import csv
import logging
import math
import os
from fractions import Fraction
from pathlib import Path
from typing import Callable

import numpy as np

from .._errors import OptivibError, positive_float

__all__ = ["TRUTH_COLUMNS", "write_ground_truth", "write_npy", "write_video"]

logger = logging.getLogger(__name__)

#: columns of the ground-truth CSV (those of ``targets.csv``); ``dx_mm, dy_mm, sigma_mm`` follow with a scale
TRUTH_COLUMNS = ("frame", "t_s", "target", "x_px", "y_px", "dx_px", "dy_px", "sigma_px", "valid", "reason")

#: pixel formats :func:`write_video` accepts, with the scene bit depth each needs
_PIX_FMTS = {"gray": 8, "yuv420p": 8, "gray16le": 16}


def _num(v: float) -> str:
    """Shortest text that reads back as the same double (``repr``), ``nan`` for NaN."""
    return "nan" if not math.isfinite(v) else repr(float(v))


def write_ground_truth(scene, path: str | os.PathLike, *, target: int = 0, mm_per_px: float | None = None) -> Path:
    """Write the true trajectory of one target as a CSV with the columns of ``targets.csv``.

    One row per frame: ``frame, t_s, target, x_px, y_px, dx_px, dy_px,
    sigma_px, valid, reason`` with ``sigma_px = 0``, ``valid = 1`` and
    ``reason = ok``; with ``mm_per_px`` also ``dx_mm, dy_mm, sigma_mm``
    (``d*_mm = d*_px * mm_per_px``, the tracker's ``--scale`` mode).

    Parameters
    ----------
    scene : Scene
        The synthetic recording.
    path : path
        Output CSV file; its folder must exist.  Written atomically.
    target : int, default 0
        Index of the target in ``scene.targets``.
    mm_per_px : float, optional
        Object-space scale, mm/px.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OptivibError
        If ``target`` is not a target of the scene, ``mm_per_px`` is not a
        positive number, or the file cannot be written.

    Notes
    -----
    ``x_px, y_px`` is the true position of the target (the centroid of its
    inner corners, :meth:`Scene.target_xy_px`, camera shake included) and
    ``dx_px, dy_px`` its displacement from frame 0, the reference the
    tracker uses.  ``t_s = frame / fps_hz``.  Numbers are written with
    ``repr`` (17 significant digits at most), so they read back exactly.

    Examples
    --------
    >>> import tempfile, pathlib, numpy as np
    >>> from optivib.synth import CheckerboardTarget, Scene, sinusoid
    >>> tg = CheckerboardTarget((40.0, 30.0), trajectory=sinusoid((0.5, 0.2), (2.0, 3.0)))
    >>> sc = Scene((60, 80), (tg,), n_frames=4, fps_hz=20.0)
    >>> p = write_ground_truth(sc, pathlib.Path(tempfile.mkdtemp()) / "truth.csv", mm_per_px=2.0)
    >>> p.read_text().splitlines()[0]
    'frame,t_s,target,x_px,y_px,dx_px,dy_px,sigma_px,valid,reason,dx_mm,dy_mm,sigma_mm'
    >>> dy_px, dy_mm = np.loadtxt(p, delimiter=",", skiprows=1, usecols=(6, 11))[1]
    >>> bool(np.isclose(dy_px, 0.2 * (np.sin(2 * np.pi * 3.0 * 0.05 + 0.5) - np.sin(0.5)), rtol=0, atol=1e-12))
    True
    >>> float(dy_mm / dy_px)
    2.0
    """
    from ..io import atomic_write

    if not (isinstance(target, (int, np.integer)) and 0 <= target < len(scene.targets)):
        raise OptivibError(f"target {target!r}: the scene has {len(scene.targets)} target(s) (index 0..)")
    if mm_per_px is not None:
        mm_per_px = positive_float(mm_per_px, "mm_per_px", "a positive scale in mm/px")
    path = Path(path)
    if not path.parent.is_dir():
        raise OptivibError(f"{path}: output folder {path.parent} does not exist")
    xy = scene.target_xy_px(target)
    dxy = xy - xy[0]
    name = scene.targets[target].name
    header = list(TRUTH_COLUMNS) + (["dx_mm", "dy_mm", "sigma_mm"] if mm_per_px is not None else [])
    with atomic_write(path) as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        for k in range(scene.n_frames):
            row = [k, _num(k / scene.fps_hz), name, _num(xy[k, 0]), _num(xy[k, 1]), _num(dxy[k, 0]),
                   _num(dxy[k, 1]), "0", 1, "ok"]
            if mm_per_px is not None:
                row += [_num(dxy[k, 0] * mm_per_px), _num(dxy[k, 1] * mm_per_px), "0"]
            w.writerow(row)
    return path


def _rate(fps_hz: float) -> Fraction:
    rate = Fraction(float(fps_hz)).limit_denominator(1001)
    if not (rate > 0 and abs(float(rate) - fps_hz) <= 1e-9 * fps_hz):
        raise OptivibError(f"fps_hz {fps_hz!r}: cannot be written as a video frame rate (a ratio with "
                           "denominator <= 1001)")
    return rate


def write_video(scene, path: str | os.PathLike, *, codec: str = "libx264", crf: int | None = 0,
                pix_fmt: str = "yuv420p", preset: str | None = "ultrafast", options: dict | None = None,
                progress: Callable[[int, int | None], None] | None = None) -> Path:
    """Encode a scene into a video file with PyAV (FFmpeg).

    The grey frames are written as the luma (Y) plane with neutral chroma
    (128) for YUV formats, or as the single plane of ``gray``/``gray16le``,
    so no colour conversion or range scaling touches the samples: with a
    lossless codec the file decodes (by :func:`optivib.io.open_video`) to
    exactly :meth:`Scene.render` frame by frame.

    Parameters
    ----------
    scene : Scene
        The recording; ``bit_depth`` 8 (``gray``, ``yuv420p``) or 16
        (``gray16le``, FFV1).
    path : path
        Output file; the container follows the suffix (``.mp4``, ``.mkv``,
        ``.avi`` ...).  Its folder must exist.  Written atomically.
    codec : str, default "libx264"
        FFmpeg encoder, e.g. ``"libx264"`` or ``"ffv1"`` (lossless).
    crf : int or None, default 0
        Constant rate factor of ``libx264``/``libx265``; 0 is lossless for
        8-bit x264 (High 4:4:4 Predictive profile, which some players, e.g.
        web browsers, cannot play); 15-23 is the usual lossy range.  Ignored
        by other codecs.
    pix_fmt : {"yuv420p", "gray", "gray16le"}, default "yuv420p"
        Pixel format written.  Use ``"gray"`` with ``ffv1`` for a compact
        lossless file; ``yuv420p`` needs an even width and height.
    preset : str or None, default "ultrafast"
        x264/x265 speed preset.  Slower presets make smaller lossy files, but
        sensor noise barely compresses, and ``"medium"`` takes ~15x longer.
        Lossy ``"medium"`` of PyAV 18's x264 is not bit-reproducible for some
        small frames (80 x 80, 96 x 96: differences up to 27 grey levels from
        run to run, single-threaded too); ``"ultrafast"`` repeats bit for bit.
    options : dict, optional
        Further encoder options (strings), e.g. ``{"qp": "0"}``.
    progress : callable, optional
        ``progress(frames_done, n_frames)``.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    OptivibError
        Unsupported ``pix_fmt`` for the scene's bit depth, odd frame size for
        ``yuv420p``, an unknown codec, or an encoder/file error (one line).

    Notes
    -----
    Frame ``k`` gets the presentation time ``k / fps_hz``.  The frame rate is
    written as a fraction with denominator <= 1001 (29.97 Hz is 30000/1001).
    """
    import av

    from ..io import atomic_path

    path = Path(path)
    if pix_fmt not in _PIX_FMTS:
        raise OptivibError(f"pix_fmt {pix_fmt!r}: expected one of {', '.join(_PIX_FMTS)}")
    if scene.bit_depth != _PIX_FMTS[pix_fmt]:
        raise OptivibError(f"pix_fmt {pix_fmt!r} needs a scene with bit_depth {_PIX_FMTS[pix_fmt]}, "
                           f"this one has {scene.bit_depth} (use write_npy for float scenes)")
    h, w = scene.image_shape
    if pix_fmt == "yuv420p" and (h % 2 or w % 2):
        raise OptivibError(f"pix_fmt yuv420p needs an even width and height, the scene is {w}x{h}")
    if not path.parent.is_dir():
        raise OptivibError(f"{path}: output folder {path.parent} does not exist")
    opts = {str(k): str(v) for k, v in (options or {}).items()}
    if codec in ("libx264", "libx265"):
        if crf is not None:
            opts.setdefault("crf", str(int(crf)))
        if preset is not None:
            opts.setdefault("preset", str(preset))
    rate = _rate(scene.fps_hz)
    chroma = np.full((h // 2, w), 128, np.uint8) if pix_fmt == "yuv420p" else None
    with atomic_path(path) as tmp:
        try:
            with av.open(str(tmp), "w", format=_container_format(path)) as container:
                try:
                    stream = container.add_stream(codec, rate=rate)
                except (av.FFmpegError, ValueError) as exc:
                    raise OptivibError(f"{path}: cannot encode with codec {codec!r} ({exc})") from None
                stream.width, stream.height, stream.pix_fmt = w, h, pix_fmt
                stream.options = opts
                for k in range(scene.n_frames):
                    img = scene.render(k)
                    if pix_fmt == "yuv420p":
                        frame = av.VideoFrame.from_ndarray(np.concatenate([img, chroma]), format="yuv420p")
                    else:
                        frame = av.VideoFrame.from_ndarray(img, format=pix_fmt)
                    frame.pts = k
                    frame.time_base = Fraction(1) / rate
                    for packet in stream.encode(frame):
                        container.mux(packet)
                    if progress is not None:
                        progress(k + 1, scene.n_frames)
                for packet in stream.encode():
                    container.mux(packet)
        except av.FFmpegError as exc:
            raise OptivibError(f"{path}: video encoding failed ({' '.join(str(exc).split())})") from None
    logger.debug("wrote %s: %d frames %dx%d, %s %s %s", path, scene.n_frames, w, h, codec, pix_fmt, opts)
    return path


def _container_format(path: Path) -> str | None:
    """FFmpeg muxer for the suffix of ``path`` (the temporary file name keeps the suffix, but be explicit)."""
    return {".mkv": "matroska", ".mp4": "mp4", ".mov": "mov", ".avi": "avi", ".nut": "nut"}.get(
        path.suffix.lower())


def write_npy(scene, path: str | os.PathLike,
              progress: Callable[[int, int | None], None] | None = None) -> Path:
    """Write a scene as an ``(n_frames, height, width)`` ``.npy`` stack, frame by frame.

    The dtype is the scene's (``uint8``, ``uint16``, or ``float64`` for
    ``bit_depth=0``); :func:`optivib.io.open_video` reads it back exactly
    (float stacks as ``float32``).  Memory stays at one frame: the file is
    filled through a memory map, written atomically.

    Raises
    ------
    OptivibError
        If the folder of ``path`` does not exist or the file cannot be written.
    """
    from ..io import atomic_path

    path = Path(path)
    if not path.parent.is_dir():
        raise OptivibError(f"{path}: output folder {path.parent} does not exist")
    dtype = {8: np.uint8, 16: np.uint16}.get(scene.bit_depth, np.float64)
    h, w = scene.image_shape
    with atomic_path(path) as tmp:
        try:
            arr = np.lib.format.open_memmap(tmp, mode="w+", dtype=dtype, shape=(scene.n_frames, h, w))
        except OSError as exc:
            raise OptivibError(f"{path}: cannot write ({exc.strerror or exc})") from None
        try:
            for k in range(scene.n_frames):
                arr[k] = scene.render(k)
                if progress is not None:
                    progress(k + 1, scene.n_frames)
            arr.flush()
        finally:
            del arr
    return path
