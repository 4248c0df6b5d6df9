"""Live frame sources of ``optivib monitor``: a file replayed, a folder a camera writes into, a network
stream or a capture device.

Each source yields :class:`LiveFrame` (a frame with its continuous frame number in the run, its
time and its arrival time) and :class:`SourceEvent` (connects, disconnects, files skipped, the
end).  A stream that stops is reopened with back-off; the gap is an event, not an error.  Frame
numbers continue across reconnections, so ``(run, target, frame)`` stays a key.
"""

from __future__ import annotations

import logging
import os
import re
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

from .._errors import OptivibError
from ..io import IMAGE_SUFFIXES, Frame, natural_sort_key, open_video

__all__ = ["LiveFrame", "SourceEvent", "LiveSource", "open_live", "source_kind"]

log = logging.getLogger(__name__)

_URL = re.compile(r"^[a-zA-Z][a-zA-Z0-9+.-]*://")
#: stream schemes FFmpeg reads (and the tests exercise udp and tcp MPEG-TS)
STREAM_SCHEMES = ("rtsp", "rtsps", "rtmp", "udp", "tcp", "srt", "http", "https", "rtp")
RECONNECT_BACKOFF_S = (0.5, 1.0, 2.0, 4.0, 8.0, 15.0, 30.0)
#: a folder's image that does not decode is skipped once it has not changed for this long (a writer may pause)
FOLDER_SETTLE_S = 2.0


@dataclass(frozen=True)
class LiveFrame:
    """One frame as it arrived: ``frame.index`` is the run's frame number, ``frame.t_s`` its time (s,
    source clock for files, arrival clock otherwise), ``arrival_s`` the host's monotonic clock when it
    arrived and ``t_utc`` the wall clock then (s since 1970)."""

    frame: Frame
    arrival_s: float
    t_utc: float


@dataclass(frozen=True)
class SourceEvent:
    """Something the store's ``events`` table records: ``kind`` (``connect``, ``disconnect``,
    ``skipped``, ``end``) and a one-line ``detail``."""

    kind: str
    detail: str


def source_kind(source: str) -> str:
    """``file``, ``folder``, ``stream`` or ``device`` (checked: a missing file is an error)."""
    text = os.fspath(source)
    m = _URL.match(text)
    if m:
        scheme = text.split("://", 1)[0].lower()
        if scheme == "file":
            return source_kind(text[7:])
        if scheme not in STREAM_SCHEMES:
            raise OptivibError(f"{redact(text)}: unsupported stream scheme {scheme!r} (expected one of "
                               f"{', '.join(STREAM_SCHEMES)})")
        return "stream"
    if text.startswith("/dev/video"):
        if not os.path.exists(text):
            raise OptivibError(f"{text}: no such capture device")
        return "device"
    p = Path(text)
    if p.is_dir():
        return "folder"
    if p.is_file():
        return "file"
    raise OptivibError(f"{text}: no such file, folder, device or stream URL")


def redact(url: str) -> str:
    """``url`` without a password or query string (for logs and the store)."""
    from ._alarms import redact_url

    return redact_url(url) if _URL.match(url) else url


class LiveSource:
    """A source of live frames (see the module docstring).

    Parameters
    ----------
    source : str
        File, folder, ``/dev/videoN`` or stream URL.
    fps_hz : float, optional
        Time base override (files: ``t = frame / fps``; folders: instead of the files' times).
    realtime : bool
        Files: deliver frames at their own rate instead of as fast as possible.
    idle_stop_s : float, optional
        Folders, streams, devices: stop when no frame arrived for this long (default: wait for ever,
        reconnecting a stream with back-off).
    open_timeout_s : float
        Streams: how long one connection attempt may wait for data.
    listen : bool
        ``rtsp://`` only: be the server a camera pushes its stream to (FFmpeg's ``rtsp_flags=listen``),
        instead of connecting to the camera.
    """

    def __init__(self, source: str, *, fps_hz: float | None = None, realtime: bool = False,
                 idle_stop_s: float | None = None, open_timeout_s: float = 10.0, poll_s: float = 0.2,
                 listen: bool = False):
        self.source = os.fspath(source)
        self.kind = source_kind(self.source)
        self.name = redact(self.source)
        self.fps_hz, self.realtime = fps_hz, realtime
        self.idle_stop_s, self.open_timeout_s, self.poll_s = idle_stop_s, open_timeout_s, poll_s
        self.stop_event = threading.Event()
        self.listen = bool(listen)
        if self.listen and not self.source.lower().startswith("rtsp://"):
            raise OptivibError(f"{self.name}: --listen waits for a camera pushing RTSP; expected an rtsp:// URL")
        if self.kind == "file":
            with open_video(self.source, fps_hz=fps_hz) as v:  # a bad file fails now, before the run
                self.image_shape = tuple(v.image_shape)

    def frames(self, start_frame: int = 0, t0_utc: float | None = None) -> Iterator[LiveFrame | SourceEvent]:
        """Frames from ``start_frame`` on (the run's frame number: files and folders skip the frames
        before it; streams number their frames from it); ``t0_utc``: the run's start (the zero of
        ``t_s`` for streams and devices)."""
        t0_utc = time.time() if t0_utc is None else t0_utc
        if self.kind == "file":
            yield from self._file(start_frame)
        elif self.kind == "folder":
            yield from self._folder(start_frame)
        else:
            yield from self._stream(start_frame, t0_utc)

    def stop(self) -> None:
        """Ask :meth:`frames` to end (from another thread)."""
        self.stop_event.set()

    # -- a file, replayed -----------------------------------------------------------------------
    def _file(self, start_frame: int):
        with open_video(self.source, fps_hz=self.fps_hz, start=start_frame) as video:
            wall0 = t_first = None
            for fr in video:
                if self.stop_event.is_set():
                    yield SourceEvent("end", "stopped")
                    return
                if self.realtime:
                    if wall0 is None:
                        wall0, t_first = time.monotonic(), fr.t_s
                    delay = (fr.t_s - t_first) - (time.monotonic() - wall0)
                    if delay > 0 and self.stop_event.wait(delay):
                        yield SourceEvent("end", "stopped")
                        return
                yield LiveFrame(fr, time.monotonic(), time.time())
            for index, reason in getattr(video, "skipped_frames", []):
                yield SourceEvent("skipped", f"frame {index}: {reason}")
            if getattr(video, "truncated", False):
                yield SourceEvent("end", str(video.truncation_message or "the file ended early"))
                return
        yield SourceEvent("end", "end of file")

    # -- a folder that a camera writes into -----------------------------------------------------
    def _folder(self, start_frame: int):
        from ..io._video import _read_image

        folder = Path(self.source)
        seen_sizes: dict[str, tuple[int, int]] = {}  # (size, mtime) of the files not taken yet, at the last look
        unreadable: dict[str, tuple] = {}  # files that did not decode: ((size, mtime), since when)
        ignored: set[str] = set()
        index = 0          # position of the next image in the folder's natural order
        last_new = time.monotonic()
        mtime0 = None
        while not self.stop_event.is_set():
            try:
                names = sorted((e.name for e in os.scandir(folder) if e.is_file()), key=natural_sort_key)
            except OSError as exc:
                yield SourceEvent("end", f"{folder}: cannot list the folder ({exc.strerror or exc})")
                return
            images = []
            for nm in names:
                if Path(nm).suffix.lower() in IMAGE_SUFFIXES:
                    images.append(nm)
                elif nm not in ignored and not nm.startswith("."):
                    ignored.add(nm)
                    yield SourceEvent("skipped", f"{folder / nm}: not an image file (ignored)")
            progressed = False
            # a file is complete when its size and time did not change since the last look; the files are
            # taken in order, up to the first one that is still being written
            now_keys = {}
            for nm in images[index:]:
                try:
                    st = (folder / nm).stat()
                except OSError:
                    continue
                now_keys[nm] = (st.st_size, st.st_mtime_ns, st.st_mtime)
            previous, seen_sizes = seen_sizes, {nm: k[:2] for nm, k in now_keys.items()}
            while index < len(images):
                path = folder / images[index]
                key = now_keys.get(images[index])
                if key is None or key[0] == 0 or previous.get(images[index]) != key[:2]:
                    break
                st_mtime = key[2]
                if mtime0 is None:
                    mtime0 = st_mtime
                if index >= start_frame:
                    try:
                        image = _read_image(str(path))
                    except OptivibError as exc:
                        # a writer that paused: wait until the file has not changed for FOLDER_SETTLE_S
                        first = unreadable.setdefault(images[index], (key[:2], time.monotonic()))
                        if first[0] != key[:2]:
                            unreadable[images[index]] = (key[:2], time.monotonic())
                            break
                        if time.monotonic() - first[1] < FOLDER_SETTLE_S:
                            break
                        unreadable.pop(images[index], None)
                        yield SourceEvent("skipped", str(exc))
                        index += 1
                        continue
                    t_s = index / self.fps_hz if self.fps_hz else st_mtime - mtime0
                    yield LiveFrame(Frame(index=index, t_s=float(t_s), image=image), time.monotonic(), time.time())
                index += 1
                progressed = True
            now = time.monotonic()
            if progressed:
                last_new = now
            elif self.idle_stop_s is not None and now - last_new >= self.idle_stop_s:
                yield SourceEvent("end", f"no new image for {self.idle_stop_s:g} s")
                return
            self.stop_event.wait(self.poll_s)
        yield SourceEvent("end", "stopped")

    # -- a stream or a device, reconnected with back-off ----------------------------------------
    def _stream(self, start_frame: int, t0_utc: float):
        index = start_frame
        attempt = 0
        last_frame_mono = time.monotonic()
        t_last = None
        while not self.stop_event.is_set():
            got = False
            try:
                for kind, payload in self._connection():
                    if kind == "event":
                        yield payload
                        continue
                    seg_t0, pts_s, image = payload
                    got = True
                    attempt = 0
                    now = time.monotonic()
                    last_frame_mono = now
                    t_s = seg_t0 - t0_utc + pts_s
                    if t_last is not None and t_s <= t_last:
                        t_s = t_last + 1e-6  # time never runs backwards within a run
                    t_last = t_s
                    yield LiveFrame(Frame(index=index, t_s=float(t_s), image=image), now, time.time())
                    index += 1
                    if self.stop_event.is_set():
                        break
            except OptivibError as exc:
                yield SourceEvent("disconnect", str(exc))
            else:
                if not self.stop_event.is_set():
                    yield SourceEvent("disconnect", f"{self.name}: stream ended")
            if self.stop_event.is_set():
                break
            idle = time.monotonic() - last_frame_mono
            if self.idle_stop_s is not None and idle >= self.idle_stop_s:
                yield SourceEvent("end", f"no frame for {self.idle_stop_s:g} s")
                return
            delay = RECONNECT_BACKOFF_S[min(attempt, len(RECONNECT_BACKOFF_S) - 1)] if not got else 0.0
            attempt += 1
            if self.idle_stop_s is not None:
                delay = min(delay, max(self.idle_stop_s - idle, 0.0))
            if delay and self.stop_event.wait(delay):
                break
        yield SourceEvent("end", "stopped")

    def _connection(self):
        """``("event", SourceEvent)`` and ``("frame", (t_utc of the first frame, pts - first pts, luma))``."""
        import av

        from ..io._video import _luma

        opts = {}
        fmt = None
        if self.kind == "device":
            fmt = "v4l2"
        elif self.source.lower().startswith("rtsp"):
            opts["rtsp_transport"] = "tcp"
        timeout_s = self.open_timeout_s if self.idle_stop_s is None else min(self.open_timeout_s, self.idle_stop_s)
        timeout = (timeout_s, timeout_s)
        if self.listen:
            # FFmpeg's RTSP server waits listen_timeout s for the camera; its interrupt timeout does not mix with it
            opts = {"rtsp_flags": "listen", "listen_timeout": str(max(int(round(timeout_s)), 1))}
            timeout = None
        try:
            container = av.open(self.source, format=fmt, options=opts, timeout=timeout)
        except (av.FFmpegError, OSError) as exc:
            raise OptivibError(f"{self.name}: cannot open ({_reason(exc, timeout_s)})") from None
        try:
            streams = list(container.streams.video)
            if not streams:
                raise OptivibError(f"{self.name}: no video stream")
            stream = streams[0]
            # slice threads only: frame threads hold frames back (a frame of delay per thread, and the last
            # frames of a stream that stops until the connection times out)
            stream.thread_type = "SLICE"
            yield "event", SourceEvent("connect", f"{self.name}: {stream.codec_context.name} "
                                                  f"{stream.codec_context.width}x{stream.codec_context.height}")
            pts0 = seg_t0 = None
            refused = 0
            for packet in container.demux(stream):
                if self.stop_event.is_set():
                    return
                try:
                    frames = packet.decode()
                    refused = 0
                except av.FFmpegError:
                    refused += 1
                    if refused > 25:
                        raise OptivibError(f"{self.name}: no decodable frame in 25 packets") from None
                    continue
                for avf in frames:
                    pts = avf.pts if avf.pts is not None else avf.best_effort_timestamp
                    tb = avf.time_base or stream.time_base
                    t = float(pts * tb) if pts is not None and tb is not None else time.monotonic()
                    if pts0 is None:
                        pts0, seg_t0 = t, time.time()
                    image, _ = _luma(avf)
                    yield "frame", (seg_t0, t - pts0, image)
        except av.FFmpegError as exc:
            raise OptivibError(f"{self.name}: {_reason(exc, timeout_s)}") from None
        finally:
            container.close()


def _reason(exc: BaseException, timeout_s: float) -> str:
    """FFmpeg's reason, with its interrupt (our timeout) said as what it is."""
    from ..io._video import _av_reason

    text = _av_reason(exc) if not isinstance(exc, OSError) else (exc.strerror or str(exc))
    return f"no data for {timeout_s:g} s" if "Immediate exit" in text else text


def open_live(source: str, **kw) -> LiveSource:
    """A :class:`LiveSource` for ``source`` (checked now: a missing file or bad URL fails before the run)."""
    return LiveSource(source, **kw)
