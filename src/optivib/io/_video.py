"""Video input: containers (PyAV), image sequences and ``.npy`` stacks as one frame stream.

:func:`open_video` opens any of the three kinds of source and returns a
:class:`VideoSource`, a re-iterable stream of :class:`Frame` objects holding
the luma (grey) image, the source frame number and the timestamp in seconds.

* **Containers** (mp4, mkv, avi, mov, ... anything FFmpeg demuxes) are decoded
  with PyAV.  For YUV and grey pixel formats the luma plane is taken directly
  from the decoded frame (no RGB round trip, no rounding); >8-bit formats
  (``yuv420p10le``, ``gray16le``, ...) give ``uint16`` with the raw sample
  values (0..1023 for 10-bit).  Timestamps are the container's presentation
  times, so variable-frame-rate files keep their true times.
* **Image sequences**: a folder, a glob pattern or an explicit list of files,
  read with OpenCV's ``IMREAD_UNCHANGED`` so 16-bit PNG/TIFF stay ``uint16``.
* **.npy stacks** of shape ``(n_frames, height, width)``, memory-mapped.

Only a few frames are held at any time, whatever the length of the source.
"""

from __future__ import annotations

import contextlib
import glob
import logging
import math
import numbers
import os
import queue
import re
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import numpy as np

from .._errors import OptivibError

__all__ = ["Frame", "FrameIndex", "VideoSource", "decoder_threads_beside_tracking", "frame_index", "open_video",
           "IMAGE_SUFFIXES", "natural_sort_key", "is_lossy"]

#: decoders whose streams are always lossless
_LOSSLESS_CODECS = frozenset({"ffv1", "rawvideo", "png", "apng", "huffyuv", "ffvhuff", "utvideo", "magicyuv",
                              "qtrle", "tiff", "bmp", "gif", "zlib", "lagarith", "ljpeg", "jpegls"})


def is_lossy(codec: str, profile: str = "") -> bool:
    """Whether a container's codec compresses lossily (unknown: assumed lossy).

    H.264/HEVC in a 4:4:4 "Predictive"/RExt profile may be lossless (x264 crf 0), so they count as
    lossless: a warning must not be raised for a file that may not deserve it.

    >>> is_lossy("h264", "High"), is_lossy("h264", "High 4:4:4 Predictive"), is_lossy("ffv1")
    (True, False, False)
    """
    if not codec or codec in _LOSSLESS_CODECS:
        return False
    if codec in ("h264", "hevc") and "4:4:4" in profile:
        return False
    return True

logger = logging.getLogger(__name__)

#: file suffixes (lower case) taken as images when a folder is opened
IMAGE_SUFFIXES = (".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp", ".pgm", ".ppm", ".pnm", ".pbm", ".webp", ".jp2",
                  ".exr", ".hdr", ".pfm", ".sr", ".ras")

#: a source whose declared frame count exceeds the decoded count by more than
#: this many frames is reported as truncated (metadata may be off by a frame or two)
_DECLARED_FRAMES_SLACK = 2

#: interpreter switch interval while a prefetch thread decodes (see _prefetched)
_PREFETCH_SWITCH_INTERVAL_S = 2e-4

#: a stream whose decoder refuses this many packets in a row has ended (see _decode_stream)
_MAX_CONSECUTIVE_DECODE_ERRORS = 25

_GLOB_MAGIC = re.compile(r"[*?[]")


@dataclass(frozen=True)
class Frame:
    """One decoded frame.

    Attributes
    ----------
    index : int
        0-based frame number in the source (not reset by ``start``).
    t_s : float
        Timestamp, s.  Containers: presentation time relative to the first
        frame of the stream; with an ``fps_hz`` override, or for sources
        without timestamps, ``index / fps_hz``.
    image : (height, width) ndarray
        Luma / grey image: ``uint8``, ``uint16`` for >8-bit sources, or
        ``float32`` for floating-point images and stacks.  The array is a
        C-contiguous copy owned by the frame.
    """

    index: int
    t_s: float
    image: np.ndarray


@dataclass(frozen=True)
class FrameIndex:
    """Where each frame of a container lies, from its packets (:func:`frame_index`): what a reader
    needs to start at any frame without decoding the ones before it.

    Attributes
    ----------
    path : str
    pts : (n_frames,) int64 ndarray
        Presentation time stamp of frame ``i`` (in the stream's time base), increasing: frame ``i``
        is the ``i``-th frame the decoder outputs.
    key_frames : (n_keys,) int64 ndarray
        Indices of the frames a decoder can start from (key frames), increasing; the first is 0.
    """

    path: str
    pts: np.ndarray
    key_frames: np.ndarray

    @property
    def n_frames(self) -> int:
        return int(self.pts.size)

    def key_frame_before(self, index: int) -> int:
        """The last key frame at or before frame ``index``."""
        return int(self.key_frames[np.searchsorted(self.key_frames, index, side="right") - 1])


def frame_index(path: str | os.PathLike) -> FrameIndex:
    """Index the frames of a video container from its packets (demuxed, not decoded: about a second
    per hour of video).

    Raises
    ------
    OptivibError
        The file cannot be read, or cannot be started at an arbitrary frame: a packet without a time
        stamp, two frames with the same one, or no key frame at its start.  A reader then decodes
        from the beginning (:func:`open_video` without ``seek_index``).
    """
    path = os.fspath(path)
    backend = _ContainerBackend(path, threads=1)
    container, stream = backend._pending
    backend._pending = None
    av = _import_av()
    pts, key = [], []
    try:
        for packet in container.demux(stream):
            if packet.size == 0:  # the flush packet at the end
                continue
            if packet.pts is None:
                raise OptivibError(f"{path}: packet {len(pts)} has no time stamp; frames cannot be found by seeking")
            pts.append(int(packet.pts))
            key.append(bool(packet.is_keyframe))
    except av.FFmpegError as exc:
        raise OptivibError(f"{path}: cannot index the packets ({_av_reason(exc)})") from None
    finally:
        container.close()
    if not pts:
        raise OptivibError(f"{path}: no video packets")
    order = np.argsort(np.asarray(pts, np.int64), kind="stable")
    p = np.asarray(pts, np.int64)[order]
    if np.any(np.diff(p) <= 0):
        raise OptivibError(f"{path}: two packets carry the same time stamp; frames cannot be found by seeking")
    k = np.flatnonzero(np.asarray(key, bool)[order])
    if k.size == 0 or k[0] != 0:
        raise OptivibError(f"{path}: the stream does not start with a key frame; frames cannot be found by seeking")
    return FrameIndex(path=path, pts=p, key_frames=k.astype(np.int64))


def natural_sort_key(name: str) -> tuple:
    """Sort key that orders embedded numbers numerically (``frame2 < frame10``).

    Examples
    --------
    >>> sorted(["f10.png", "f2.png", "F1.png"], key=natural_sort_key)
    ['F1.png', 'f2.png', 'f10.png']
    """
    parts = re.split(r"(\d+)", name)
    # parts alternates text, number, text, ... so positions always hold the same type
    key = tuple(int(p) if i % 2 else p.casefold() for i, p in enumerate(parts))
    return key + (name,)


# ---------------------------------------------------------------------------
# backends: each yields (index, t_native_s or None, image) for index in [start, stop)
# ---------------------------------------------------------------------------

class _Backend:
    """What :class:`VideoSource` needs from a kind of source; subclasses implement :meth:`frames`."""

    kind: str
    path: str
    files: tuple[str, ...] = ()
    native_fps_hz: float | None = None
    n_total: int | None = None          # frames in the whole source, if known (may be approximate)
    bit_depth: int | None = None        # bits per sample of the source, if known
    n_seen = 0                          # frames seen by the last pass (decoded or listed)
    failure_reason = ""                 # why the last pass stopped early, if it did
    skipped: list = []                  # (index, reason) of frames the last pass could not decode and skipped

    def frames(self, start: int, stop: int | None,
               note_truncated: Callable[[str], None]) -> Iterator[tuple[int, float | None, np.ndarray]]:
        raise NotImplementedError


def _import_av():
    import av  # heavy: imported only when a container is opened
    return av


def _import_cv2():
    import cv2
    return cv2


def _av_reason(exc: BaseException) -> str:
    """One-line reason from a PyAV/FFmpeg exception (drops the errno and the file name)."""
    text = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    return " ".join(str(text).split())


class _ContainerBackend(_Backend):
    """A video stream in a container, decoded with PyAV."""

    kind = "container"

    def __init__(self, path: str, threads: int | None = None):
        self.path = path
        self.threads = threads
        self.seek_index: FrameIndex | None = None  # set by open_video(seek_index=...): start by seeking
        self._pending: tuple | None = None
        container, stream = self._open()
        self._pending = (container, stream)
        rate = stream.average_rate or stream.guessed_rate
        self.native_fps_hz = float(rate) if rate else None
        cc = stream.codec_context
        self.codec = str(cc.name)
        self.codec_profile = str(getattr(cc, "profile", "") or "")
        self.n_declared = int(stream.frames or 0) or None
        self.duration_s = None
        if stream.duration is not None and stream.time_base is not None:
            self.duration_s = float(stream.duration * stream.time_base)
        elif container.duration is not None and len(container.streams) == 1:
            self.duration_s = container.duration / 1_000_000  # AV_TIME_BASE
        if self.n_declared is not None:
            self.n_total = self.n_declared
        elif self.duration_s is not None and self.native_fps_hz:
            self.n_total = int(round(self.duration_s * self.native_fps_hz))

    def _open(self):
        av = _import_av()
        try:
            container = av.open(self.path, metadata_errors="ignore")
        except av.error.EOFError:
            raise OptivibError(f"{self.path}: file ends before any video data (empty or cut off)") from None
        except av.FFmpegError as exc:
            hint = ""
            if Path(self.path).suffix.lower() in (".mp4", ".mov", ".m4v", ".3gp"):
                hint = ("; if the recording was cut off, the MP4/MOV index (moov atom) is missing "
                        "and the file cannot be read without repair")
            raise OptivibError(f"{self.path}: not a readable video ({_av_reason(exc)}){hint}") from None
        try:
            if container.format.name == "tty":  # FFmpeg's ANSI-art demuxer accepts any text file
                raise OptivibError(f"{self.path}: not a video file (text)")
            streams = [s for s in container.streams.video
                       if not (s.disposition & av.stream.Disposition.attached_pic)]
            if not streams:
                raise OptivibError(f"{self.path}: no video stream found")
            stream = streams[0]
            if stream.codec_context is None:
                raise OptivibError(f"{self.path}: no decoder for the video codec of this file")
            if self.threads is None:
                stream.thread_type = "AUTO"  # FFmpeg's choice: frame and slice threads, one per core
            elif self.threads > 1:
                stream.thread_type = "AUTO"
                stream.codec_context.thread_count = int(self.threads)
            else:
                stream.codec_context.thread_count = 1
        except BaseException:
            container.close()
            raise
        return container, stream

    def close(self) -> None:
        if self._pending is not None:
            self._pending[0].close()
            self._pending = None

    def frames(self, start, stop, note_truncated):
        av = _import_av()
        if self._pending is not None:
            container, stream = self._pending
            self._pending = None
        else:
            container, stream = self._open()
        failure: list[BaseException] = []
        self.skipped = []
        n_seen = 0
        pts0 = None
        t_prev = None
        shape = None
        stopped_at_stop = False
        seek = self.seek_index if start > 0 else None
        if seek is not None:
            # start at the key frame before `start`; each frame's index is its time stamp's place in the
            # index, and the frames must follow it one by one (else the file is not frame-accurately seekable)
            key = seek.key_frame_before(start)
            pts0 = int(seek.pts[0])
            n_seen = key
            try:
                container.seek(int(seek.pts[key]), stream=stream, backward=True, any_frame=False)
            except av.FFmpegError as exc:
                container.close()
                raise OptivibError(f"{self.path}: cannot seek to frame {key} ({_av_reason(exc)})") from None
        decoded = _decode_stream(av, container, stream, failure)
        try:
            for avf in decoded:
                if seek is not None:
                    pts = None if isinstance(avf, _Skipped) else _frame_pts(avf)
                    if pts is None:
                        raise OptivibError(f"{self.path}: a frame after frame {n_seen - 1} has no time stamp or "
                                           f"cannot be decoded; the file is not frame-accurately seekable")
                    if pts < seek.pts[key]:
                        continue  # a leading frame of an open GOP: it belongs before the key frame
                    pos = int(np.searchsorted(seek.pts, pts))
                    if pos != n_seen or pos >= seek.n_frames or seek.pts[pos] != pts:
                        raise OptivibError(f"{self.path}: after seeking, frame {n_seen} has time stamp {pts}, "
                                           f"the index expects {seek.pts[min(n_seen, seek.n_frames - 1)]}; "
                                           f"the file is not frame-accurately seekable")
                index = n_seen
                n_seen += 1
                self.n_seen = n_seen
                if isinstance(avf, _Skipped):  # its index stays taken: the frames after it keep theirs
                    if index >= start and (stop is None or index < stop):
                        self.skipped.append((index, _av_reason(avf.exc)))
                        logger.warning("%s: frame %d could not be decoded (%s); skipped", self.path, index,
                                       _av_reason(avf.exc))
                    continue
                pts = _frame_pts(avf)
                if index == 0:
                    pts0 = pts
                t = None
                if pts is not None and pts0 is not None:
                    time_base = avf.time_base or stream.time_base
                    t = float((pts - pts0) * Fraction(time_base))
                elif pts0 is not None and t_prev is not None and self.native_fps_hz:
                    t = t_prev + 1.0 / self.native_fps_hz  # a frame without pts inside a timed stream
                t_prev = t
                if index < start:
                    continue
                if stop is not None and index >= stop:
                    stopped_at_stop = True
                    break
                image, bits = _luma(avf)
                if shape is None:
                    shape = (image.shape, image.dtype)
                    self.bit_depth = bits
                elif (image.shape, image.dtype) != shape:
                    failure.append(OptivibError(
                        f"frame size/type changed from {_fmt_shape(shape)} to "
                        f"{_fmt_shape((image.shape, image.dtype))}"))
                    n_seen -= 1
                    self.n_seen = n_seen
                    break
                yield index, t, image
        finally:
            decoded.close()
            container.close()
        if stopped_at_stop:
            return
        kept = max(0, n_seen - start)
        if failure:
            self.failure_reason = _av_reason(failure[0])
            note_truncated(f"{self.path}: decoding stopped at frame {n_seen} "
                           f"({_av_reason(failure[0])}); {kept} frames kept")
            return
        want = self.n_declared if stop is None or self.n_declared is None else min(stop, self.n_declared)
        if want is not None and want - n_seen > _DECLARED_FRAMES_SLACK:
            note_truncated(f"{self.path}: container declares {self.n_declared} frames but only {n_seen} "
                           f"could be decoded; {kept} frames kept")
            return
        if self.n_declared is None and self.duration_s and self.native_fps_hz and t_prev is not None:
            # no frame count in the header (mkv, webm, ts): compare the end time with the duration
            dt_s = 1.0 / self.native_fps_hz
            missing_s = self.duration_s - (t_prev + dt_s)
            reached_stop = stop is not None and n_seen >= stop
            if not reached_stop and missing_s > max(3 * dt_s, 0.05 * self.duration_s):
                note_truncated(f"{self.path}: container duration is {self.duration_s:.3f} s but decoding "
                               f"ended at {t_prev:.3f} s after {n_seen} frames; {kept} frames kept")


def _frame_pts(avf):
    """A decoded frame's presentation time stamp (the decoder's best guess where the packet had none)."""
    return avf.pts if avf.pts is not None else avf.best_effort_timestamp


class _Skipped:
    """A packet of the stream that the decoder refused (corrupt data): one frame flagged and skipped."""

    def __init__(self, exc: BaseException):
        self.exc = exc


def _decode_stream(av, container, stream, failure: list) -> Iterator:
    """Decoded frames of ``stream``, and a :class:`_Skipped` for each packet the decoder refused.

    A corrupt packet in the middle of the stream costs its frame, not the rest of the recording;
    after ``_MAX_CONSECUTIVE_DECODE_ERRORS`` refused packets in a row, or any demux (container
    read) error, the stream ends and the error is appended to ``failure``.  After the end the
    decoder is flushed so frames it already holds are not lost.
    """
    packets = container.demux(stream)
    refused = 0
    while True:
        try:
            packet = next(packets)
        except StopIteration:
            break
        except av.FFmpegError as exc:
            failure.append(exc)
            break
        try:
            decoded = packet.decode()
        except av.FFmpegError as exc:
            refused += 1
            if refused > _MAX_CONSECUTIVE_DECODE_ERRORS:
                failure.append(exc)
                break
            if packet.size:
                yield _Skipped(exc)
            continue
        refused = 0
        yield from decoded
    try:
        decoded = stream.codec_context.decode(None)
    except av.FFmpegError:
        decoded = []
    yield from decoded


def _luma(avf) -> tuple[np.ndarray, int]:
    """Luma of a decoded PyAV frame as a contiguous ``uint8``/``uint16`` array, and its bit depth.

    For pixel formats whose plane 0 holds only luma (planar/semi-planar YUV,
    grey) the plane is copied directly, dropping the ``line_size`` padding.
    Other formats (RGB, packed YUV, palette, Bayer) are converted to grey by
    FFmpeg's swscale.
    """
    fmt = avf.format
    comps = fmt.components
    name = fmt.name
    c0 = comps[0] if comps else None
    direct = (c0 is not None and c0.is_luma and c0.plane == 0 and 8 <= c0.bits <= 16
              and all(c.plane != 0 for c in comps[1:])
              and not fmt.is_bayer and not fmt.has_palette and "f16" not in name and "f32" not in name)
    if direct:
        itemsize = 1 if c0.bits <= 8 else 2
        dtype = np.dtype(np.uint8) if itemsize == 1 else np.dtype(">u2" if fmt.is_big_endian else "<u2")
        plane = avf.planes[0]
        h, w = avf.height, avf.width
        stride = plane.line_size // itemsize
        rows = np.frombuffer(plane, dtype, count=h * stride).reshape(h, stride)[:, :w]
        return rows.astype(np.uint8 if itemsize == 1 else np.uint16, order="C", copy=True), c0.bits
    bits = max((c.bits for c in comps if not c.is_alpha), default=8)
    grey = avf.reformat(format="gray16le" if bits > 8 else "gray").to_ndarray()
    return np.array(grey, order="C", copy=True), (16 if bits > 8 else 8)


def _fmt_shape(shape_dtype) -> str:
    (h, w), dtype = shape_dtype
    return f"{h}x{w} (h x w) {np.dtype(dtype).name}"


class _ImageBackend(_Backend):
    """A sequence of image files, one frame each."""

    kind = "images"

    def __init__(self, path: str, files: Sequence[str]):
        self.path = path
        self.files = tuple(files)
        self.n_total = len(self.files)

    def frames(self, start, stop, note_truncated):
        end = len(self.files) if stop is None else min(stop, len(self.files))
        self.n_seen = len(self.files)
        ref = None
        for index in range(start, end):
            file = self.files[index]
            image = _read_image(file)
            if ref is None:
                ref = (file, image.shape, image.dtype)
                self.bit_depth = image.dtype.itemsize * 8
            elif image.shape != ref[1] or image.dtype != ref[2]:
                raise OptivibError(
                    f"{file}: image is {_fmt_shape((image.shape, image.dtype))} but {ref[0]} is "
                    f"{_fmt_shape((ref[1], ref[2]))}; all images of a sequence must match")
            yield index, None, image


def _read_image(file: str) -> np.ndarray:
    cv2 = _import_cv2()
    try:
        data = np.fromfile(file, np.uint8)  # imdecode of the bytes also copes with non-ASCII paths
    except OSError as exc:
        raise OptivibError(f"{file}: cannot read image ({exc.strerror or exc})") from None
    image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if image is None:
        raise OptivibError(f"{file}: not a readable image (expected PNG, TIFF, JPEG or BMP)")
    if image.ndim == 3:
        channels = image.shape[2]
        if channels == 1:
            image = image[:, :, 0]
        elif channels == 3:
            image = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        elif channels == 4:
            image = cv2.cvtColor(image, cv2.COLOR_BGRA2GRAY)
        else:
            raise OptivibError(f"{file}: expected a grey, colour or colour+alpha image, got {channels} channels")
    if image.dtype not in (np.uint8, np.uint16, np.float32):
        raise OptivibError(f"{file}: expected 8-bit, 16-bit or float32 samples, got {image.dtype.name}")
    return np.ascontiguousarray(image)


class _NpyBackend(_Backend):
    """A ``(n_frames, height, width)`` array in a ``.npy`` file, memory-mapped."""

    kind = "npy"

    def __init__(self, path: str):
        self.path = path
        array = self._load()
        self.n_total = array.shape[0]
        self.bit_depth = self._dtype(array).itemsize * 8

    def _load(self) -> np.ndarray:
        try:
            array = np.load(self.path, mmap_mode="r", allow_pickle=False)
        except (ValueError, OSError, EOFError) as exc:
            reason = " ".join(str(exc).split()) or type(exc).__name__
            raise OptivibError(f"{self.path}: not a readable .npy array ({reason})") from None
        if not isinstance(array, np.ndarray):
            raise OptivibError(f"{self.path}: expected a single .npy array, got an .npz archive")
        shape = array.shape
        if not (array.ndim == 3 or (array.ndim == 4 and shape[3] == 1)) or 0 in shape[1:3]:
            raise OptivibError(f"{self.path}: expected an array of shape (n_frames, height, width) "
                               f"or (n_frames, height, width, 1), got shape {shape}")
        self._dtype(array)
        return array

    def _dtype(self, array: np.ndarray) -> np.dtype:
        dt = array.dtype
        if dt in (np.uint8, np.uint16):
            return np.dtype(dt)
        if dt.kind == "f":
            return np.dtype(np.float32)
        raise OptivibError(f"{self.path}: expected uint8, uint16 or float samples, got {dt.name}")

    def frames(self, start, stop, note_truncated):
        array = self._load()
        dtype = self._dtype(array)
        n = array.shape[0]
        self.n_seen = n
        end = n if stop is None else min(stop, n)
        try:
            for index in range(start, end):
                image = np.array(array[index].reshape(array.shape[1:3]), dtype=dtype, order="C", copy=True)
                yield index, None, image
        finally:
            del array  # drop the memory map


# ---------------------------------------------------------------------------
# the public source object
# ---------------------------------------------------------------------------

class VideoSource:
    """A re-iterable, streaming source of :class:`Frame` objects.

    Created by :func:`open_video`, which decodes the first frame eagerly, so
    :attr:`image_shape`, :attr:`dtype` and :meth:`first` are available at
    once.  Each ``for frame in source`` pass reopens the source and yields
    the frames ``start <= index < stop``; only a few frames are in memory at a
    time.

    Attributes
    ----------
    path : str
        What was opened: a file, a folder or a glob pattern (for an explicit
        list of images, the folder of the first file).
    kind : {"container", "images", "npy"}
    files : tuple of str
        The image files, in order (image sequences only; empty otherwise).
    image_shape : (int, int)
        ``(height, width)``, px.
    dtype : numpy.dtype
        ``uint8``, ``uint16`` (>8-bit sources) or ``float32``.
    bit_depth : int
        Bits per sample of the source (8, 10, 12, 16, or 32 for float).
        ``uint16`` images hold the raw values, e.g. 0..1023 for 10-bit video.
    fps_hz : float or None
        Frame rate actually used, Hz: the override if given, else the
        container's average rate; ``None`` if unknown.
    fps_source : {"override", "container", "none"}
    codec, codec_profile : str
        Decoder and profile of a container's video stream (``""`` otherwise).
    n_frames : int or None
        Number of frames expected in ``[start, stop)``: from the container
        header or its duration (may be approximate), exact for image
        sequences, stacks and after one complete pass; ``None`` if unknown.
    start, stop : int, int or None
        Frame range, ``stop`` exclusive.
    truncated : bool
        Set during iteration if the source ended early (a decode error, or
        fewer frames than the container declares).  Never reset.
    truncation_message : str
        One line explaining ``truncated`` ("" if not truncated).
    skipped_frames : list of (int, str)
        Frames of the last pass that could not be decoded and were skipped (a warning each).
    """

    def __init__(self, backend: _Backend, *, fps_hz: float | None, start: int, stop: int | None,
                 prefetch: int):
        self._backend = backend
        self.path = backend.path
        self.kind = backend.kind
        self.files = backend.files
        self.start = start
        self.stop = stop
        self.prefetch = prefetch
        self.truncated = False
        self.truncation_message = ""
        self._n_counted: int | None = None
        self._lock = threading.Lock()
        self._opening = True
        if fps_hz is not None:
            self.fps_hz: float | None = float(fps_hz)
            self.fps_source = "override"
            if backend.native_fps_hz and not math.isclose(backend.native_fps_hz, fps_hz, rel_tol=1e-6):
                logger.info("%s: using --fps %g Hz instead of the container's %g Hz; t_s = index / fps",
                            self.path, fps_hz, backend.native_fps_hz)
        elif backend.native_fps_hz:
            self.fps_hz = backend.native_fps_hz
            self.fps_source = "container"
        else:
            self.fps_hz = None
            self.fps_source = "none"
            if backend.kind != "container":
                logger.warning("%s: no frame rate is known for %s; timestamps are frame numbers (1 Hz). "
                               "Pass --fps HZ to set it", self.path,
                               "an image sequence" if backend.kind == "images" else "a .npy stack")
        gen = self._generate()
        try:
            first = next(gen)
        except StopIteration:
            self._raise_empty()
        self._first = first
        self.image_shape: tuple[int, int] = (int(first.image.shape[0]), int(first.image.shape[1]))
        self.dtype = first.image.dtype
        #: decoder name ("h264", "ffv1", ...) and profile; "" for image sequences and stacks
        self.codec = getattr(backend, "codec", "")
        self.codec_profile = getattr(backend, "codec_profile", "")
        if backend.bit_depth is not None:
            self.bit_depth = backend.bit_depth
        else:
            self.bit_depth = 32 if self.dtype == np.float32 else self.dtype.itemsize * 8
        self._pending: Iterator[Frame] | None = _resume(first, gen)
        self._pending_gen = gen
        self._opening = False
        logger.info("opened %s: %s, %d x %d px (w x h), %s, %s, frames %d..%s",
                    self.path, self.kind, self.image_shape[1], self.image_shape[0], self.dtype.name,
                    f"{self.fps_hz:g} Hz ({self.fps_source})" if self.fps_hz else "no frame rate",
                    start, "end" if stop is None else stop - 1)

    def _raise_empty(self):
        backend = self._backend
        reason = f" ({backend.failure_reason})" if backend.failure_reason else ""
        self._close_backend()
        if backend.n_seen == 0:
            raise OptivibError(f"{self.path}: no frames could be decoded{reason}")
        raise OptivibError(f"{self.path}: --start {self.start} is beyond the end of the source "
                           f"({backend.n_seen} frames)")

    # -- attributes --------------------------------------------------------
    @property
    def skipped_frames(self) -> list[tuple[int, str]]:
        """``(index, reason)`` of the frames the last pass could not decode (corrupt packets), skipped."""
        return list(getattr(self._backend, "skipped", ()))

    @property
    def n_frames(self) -> int | None:
        if self._n_counted is not None:
            return self._n_counted
        total = self._backend.n_total
        if total is None:
            return None
        end = total if self.stop is None else min(total, self.stop)
        return max(0, end - self.start)

    def __repr__(self) -> str:
        return (f"VideoSource(path={self.path!r}, kind={self.kind!r}, image_shape={self.image_shape}, "
                f"dtype={self.dtype.name}, fps_hz={self.fps_hz}, n_frames={self.n_frames}, "
                f"start={self.start}, stop={self.stop})")

    # -- iteration ---------------------------------------------------------
    def first(self) -> Frame:
        """The frame at ``start`` (decoded when the source was opened)."""
        return self._first

    def __iter__(self) -> Iterator[Frame]:
        with self._lock:
            frames, self._pending = self._pending, None
        if frames is None:
            frames = self._generate()
        if self.prefetch > 0:
            return _prefetched(frames, self.prefetch)
        return frames

    def _note_truncated(self, message: str) -> None:
        self.truncated = True
        self.truncation_message = message
        if not self._opening:  # an empty source is reported by open_video's error instead
            logger.warning("%s", message)

    def _generate(self) -> Iterator[Frame]:
        fps = self.fps_hz
        override = self.fps_source == "override"
        n_yielded = 0
        t_last = None
        warned_time = False
        completed = False
        inner = self._backend.frames(self.start, self.stop, self._note_truncated)
        with contextlib.closing(inner):
            for index, t_native, image in inner:
                if override:
                    t_s = index / fps
                elif t_native is not None:
                    t_s = t_native
                else:
                    t_s = index / fps if fps else float(index)
                if t_last is not None and t_s <= t_last and not warned_time:
                    logger.warning("%s: timestamps do not increase at frame %d (%.6f s after %.6f s); "
                                   "pass --fps to use index / fps instead", self.path, index, t_s, t_last)
                    warned_time = True
                t_last = t_s
                n_yielded += 1
                yield Frame(index, t_s, image)
            completed = True
        if completed:
            self._n_counted = n_yielded

    # -- resources ---------------------------------------------------------
    def _close_backend(self) -> None:
        close = getattr(self._backend, "close", None)
        if close is not None:
            close()

    def close(self) -> None:
        """Release the decoder kept open since :func:`open_video` (iterating again reopens the source)."""
        with self._lock:
            pending, self._pending = self._pending, None
        if pending is not None:
            pending.close()
            self._pending_gen.close()
        self._close_backend()

    def __enter__(self) -> VideoSource:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()


def _resume(first: Frame, frames: Iterator[Frame]) -> Iterator[Frame]:
    """The pass started by :func:`open_video`: its first frame, then the rest."""
    with contextlib.closing(frames):
        yield first
        yield from frames


_END = object()


class _Failed:
    def __init__(self, exc: BaseException):
        self.exc = exc


def _prefetched(frames: Iterator[Frame], depth: int) -> Iterator[Frame]:
    """Run ``frames`` in a background thread, ``depth`` frames ahead of the consumer."""
    q: queue.Queue = queue.Queue(depth)
    stop = threading.Event()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                q.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def work() -> None:
        try:
            for frame in frames:
                if not put(frame):
                    return
            put(_END)
        except BaseException as exc:  # handed to the consumer, which re-raises it
            put(_Failed(exc))
        finally:
            close = getattr(frames, "close", None)
            if close is not None:
                close()

    thread = threading.Thread(target=work, name="optivib-prefetch", daemon=True)
    # PyAV releases the GIL while FFmpeg decodes, but gets it back only at the interpreter's switch
    # interval (5 ms by default), which starves the decoder while the consumer computes: a shorter
    # interval for the life of the prefetch lets decoding and tracking overlap on two cores.
    switch = sys.getswitchinterval()
    sys.setswitchinterval(min(switch, _PREFETCH_SWITCH_INTERVAL_S))
    thread.start()
    try:
        while True:
            item = q.get()
            if item is _END:
                return
            if isinstance(item, _Failed):
                raise item.exc
            yield item
    finally:
        stop.set()
        with contextlib.suppress(queue.Empty):
            while True:
                q.get_nowait()
        thread.join(timeout=10)
        sys.setswitchinterval(switch)
        if thread.is_alive():  # pragma: no cover - decoder stuck in FFmpeg
            logger.debug("prefetch thread still decoding after the consumer stopped")


# ---------------------------------------------------------------------------
# open_video
# ---------------------------------------------------------------------------

def _check_int(name: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise OptivibError(f"{name}: expected an integer >= {minimum}, got {value!r}")
    value = int(value)
    if value < minimum:
        raise OptivibError(f"{name}: expected an integer >= {minimum}, got {value}")
    return value


def _list_folder(folder: Path) -> list[str]:
    files = [str(p) for p in folder.iterdir()
             if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".") and p.is_file()]
    if not files:
        raise OptivibError(f"{folder}: no image files ({', '.join(IMAGE_SUFFIXES)}) in folder")
    return sorted(files, key=lambda f: natural_sort_key(os.path.basename(f)))


def _list_pattern(pattern: str) -> list[str]:
    files = [f for f in glob.glob(pattern) if os.path.isfile(f)]
    if not files:
        raise OptivibError(f"{pattern}: pattern matches no files")
    return sorted(files, key=natural_sort_key)


def open_video(source: str | os.PathLike | Sequence[str | os.PathLike], *, fps_hz: float | None = None,
               start: int = 0, stop: int | None = None, prefetch: int = 0,
               decoder_threads: int | None = None, seek_index: FrameIndex | None = None) -> VideoSource:
    """Open a video file, image sequence or ``.npy`` stack as a stream of luma frames.

    Parameters
    ----------
    source : str, path-like, or sequence of those
        * a video container (mp4, mkv, avi, mov, ... anything FFmpeg reads);
        * a folder of images (PNG, TIFF, JPEG, BMP, ...), in natural order
          (``frame2`` before ``frame10``); hidden files are ignored;
        * a glob pattern such as ``"frames/*.tif"`` (natural order);
        * an explicit list of image files (kept in the given order);
        * a single image file (one frame);
        * a ``.npy`` array of shape ``(n_frames, height, width)`` (or
          ``(n_frames, height, width, 1)``), memory-mapped.
    fps_hz : float, optional
        Frame rate override, Hz.  If given, ``t_s = index / fps_hz`` for
        every frame, ignoring container timestamps (high-speed clips are
        often stored at a nominal container rate).  Without it, containers
        use their per-frame timestamps, and image sequences/stacks use
        ``t_s = index`` (1 Hz) with a logged warning.
    start, stop : int, optional
        Frame range ``start <= index < stop`` (``stop=None``: to the end).
        Frame numbers and times refer to the whole source: the first frame
        yielded has ``index == start`` and its true timestamp.  Containers
        are decoded from the beginning up to ``start`` (seeking by time is
        inexact), unless ``seek_index`` is given.
    prefetch : int, optional
        If > 0, decode in a background thread up to ``prefetch`` frames
        ahead of the consumer (PyAV releases the GIL while decoding).  The
        frames yielded are the same.
    decoder_threads : int, optional
        Threads of a container's decoder (``None``: FFmpeg's choice, one per
        core).  While a tracker computes on one core, a decoder that keeps
        to the others (:func:`decoder_threads_beside_tracking`) loses less
        to switching than one that spreads over all of them.
    seek_index : FrameIndex, optional
        The container's :func:`frame_index`: the reader then seeks to the key
        frame before ``start`` and decodes from there, checking every frame's
        time stamp against the index (an :class:`~optivib.OptivibError` while
        iterating if they disagree).  The frames are those of a pass from the
        beginning.

    Returns
    -------
    VideoSource
        Re-iterable stream of :class:`Frame`.  The first frame has been
        decoded (``source.first()``).

    Raises
    ------
    OptivibError
        If the source does not exist or matches no files, is not a readable
        video, image or array, has no video stream or no frames, if images
        differ in size or sample type (raised while iterating, naming the
        file), or if ``start``/``stop``/``fps_hz`` are invalid or ``start`` is
        beyond the end.

    Notes
    -----
    A container that ends early (a file cut off while recording or copying,
    or a decode error) is not an error: iteration yields the frames that
    could be decoded, then sets ``truncated`` and ``truncation_message`` and
    logs a warning.  The same happens when the container declares more
    frames than could be decoded.

    Luma is taken directly from the decoded Y plane for YUV and grey pixel
    formats, so values are the encoded ones (limited range 16..235 for most
    8-bit video); RGB and other formats are converted to grey by FFmpeg.

    Examples
    --------
    >>> import tempfile, numpy as np
    >>> stack = np.arange(3 * 4 * 5, dtype=np.uint8).reshape(3, 4, 5)
    >>> path = tempfile.mkdtemp() + "/stack.npy"
    >>> np.save(path, stack)
    >>> with open_video(path, fps_hz=100.0, start=1) as src:
    ...     print(src.kind, src.image_shape, src.n_frames, [(f.index, f.t_s) for f in src])
    npy (4, 5) 2 [(1, 0.01), (2, 0.02)]
    """
    start = _check_int("--start", start, 0)
    if stop is not None:
        if isinstance(stop, bool) or not isinstance(stop, numbers.Integral) or stop <= start:
            raise OptivibError(f"--stop: expected a frame number greater than --start ({start}), got {stop!r}")
        stop = int(stop)
    prefetch = _check_int("prefetch", prefetch, 0)
    if fps_hz is not None:
        try:
            ok = math.isfinite(float(fps_hz)) and float(fps_hz) > 0
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise OptivibError(f"--fps: expected a positive frame rate in Hz, got {fps_hz!r}")
        fps_hz = float(fps_hz)

    if decoder_threads is not None:
        decoder_threads = _check_int("decoder_threads", decoder_threads, 1)
    backend = _backend_for(source, decoder_threads)
    if seek_index is not None and backend.kind == "container":
        backend.seek_index = seek_index
    if backend.n_total == 0 and backend.kind != "container":
        raise OptivibError(f"{backend.path}: no frames (the stack is empty)")
    if backend.n_total is not None and backend.kind != "container" and start >= backend.n_total:
        raise OptivibError(f"{backend.path}: --start {start} is beyond the end of the source "
                           f"({backend.n_total} frames)")
    return VideoSource(backend, fps_hz=fps_hz, start=start, stop=stop, prefetch=prefetch)


def decoder_threads_beside_tracking() -> int:
    """Decoder threads that leave one core to a tracker: the cores this process may use, less one."""
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        n = os.cpu_count() or 1
    return max(1, n - 1)


def _backend_for(source, decoder_threads: int | None = None) -> _Backend:
    if isinstance(source, (str, os.PathLike)):
        text = os.fspath(source)
        if isinstance(text, bytes):
            text = os.fsdecode(text)
        path = Path(text)
        if path.is_dir():
            return _ImageBackend(text, _list_folder(path))
        if path.is_file():
            suffix = path.suffix.lower()
            if suffix == ".npy":
                return _NpyBackend(text)
            if suffix in IMAGE_SUFFIXES:
                return _ImageBackend(text, [text])
            return _ContainerBackend(text, decoder_threads)
        if _GLOB_MAGIC.search(text):
            return _ImageBackend(text, _list_pattern(text))
        raise OptivibError(f"{text}: no such file or folder")
    if isinstance(source, bytes):
        return _backend_for(os.fsdecode(source), decoder_threads)
    if isinstance(source, Sequence):
        files = [os.fspath(f) for f in source]
        if not files:
            raise OptivibError("image list: expected at least one image file, got an empty list")
        for f in files:
            if not os.path.isfile(f):
                raise OptivibError(f"{f}: no such image file")
        return _ImageBackend(os.path.dirname(files[0]) or ".", files)
    raise OptivibError(f"video source: expected a file, folder, glob pattern or list of images, "
                       f"got {type(source).__name__}")
