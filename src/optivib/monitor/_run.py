"""The monitoring loop: live frames -> the trackers of ``optivib track`` -> the store, peaks and alarms.

A reader thread takes frames from the :class:`~optivib.monitor._sources.LiveSource` into a bounded
queue; the main thread runs the tracker that :meth:`optivib.config.MeasureConfig.tracker` builds
(the same object and the same numbers as ``optivib track`` on the same frames), converts to mm as
``optivib track`` does, and commits the samples with their alarms, peaks and events in one
transaction at least every ``batch_s``.  When the tracker falls behind a live source, the reader
drops frames and counts them (an ``events`` row per batch and ``runs.dropped_frames``); a file
replayed as fast as possible waits instead.

``resume``: the run of the same source continues.  Its trackers start again on the stored
reference frames (the same template, so the same zero); a file or folder continues from the first
frame not yet stored, a stream as a new segment whose gap is an event.  Nothing committed is lost
or stored twice (a sample's key is its run, target and frame).
"""

from __future__ import annotations

import logging
import queue
import signal
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from .._errors import OptivibError
from ..config import MeasureConfig
from ._sources import LiveFrame, LiveSource, SourceEvent
from ._store import Store

__all__ = ["MonitorOptions", "MonitorResult", "run_monitor"]

log = logging.getLogger("optivib.monitor")


@dataclass(frozen=True)
class MonitorOptions:
    """Settings of the monitoring loop (the ``monitor`` section of ``monitor.yaml``).

    Attributes
    ----------
    window_s, hop_s : float
        Rolling spectrum window and hop (default half the window), s of source time.
    n_peaks : int
        Peaks stored per window and series.
    batch_s : float
        Longest time between a frame's arrival and the commit of its samples, s (<= 1).
    queue_mb : float
        Frames waiting for the tracker (MB of images; e.g. 256 MB: 870 frames of 640x480, 4 s at 60 frames/s
        of 1080p) before a live source's frames are dropped.  The queue absorbs the reference's build
        (about a second) and the tracker's slower frames.
    realtime : bool
        A replayed file is delivered at its own frame rate (else as fast as the tracker goes).
    idle_stop_s : float or None
        Stop when no frame arrived for this long (folders, streams; default: run until stopped).
    open_timeout_s : float
        Streams: how long one connection attempt waits for data before it is retried, s.
    listen : bool
        ``rtsp://``: wait for a camera that pushes its stream (be the RTSP server).
    """

    window_s: float = 60.0
    hop_s: float | None = None
    n_peaks: int = 3
    batch_s: float = 0.25
    queue_mb: float = 256.0
    realtime: bool = False
    idle_stop_s: float | None = None
    open_timeout_s: float = 10.0
    listen: bool = False

    def __post_init__(self):
        if not 0 < self.batch_s <= 1.0:
            raise OptivibError(f"monitor.batch_s {self.batch_s:g}: expected a time in (0, 1] s")
        if not self.window_s > 0:
            raise OptivibError(f"monitor.window_s {self.window_s:g}: expected a positive window, s")
        if self.hop_s is not None and not 0 < self.hop_s <= self.window_s:
            raise OptivibError(f"monitor.hop_s {self.hop_s:g}: expected a hop in (0, window_s] s")
        if not self.queue_mb > 0:
            raise OptivibError(f"monitor.queue_mb {self.queue_mb:g}: expected a positive size, MB")
        if self.idle_stop_s is not None and not self.idle_stop_s > 0:
            raise OptivibError(f"monitor.idle_stop_s {self.idle_stop_s:g}: expected a positive time, s")


@dataclass(frozen=True)
class MonitorResult:
    """How a monitoring run ended."""

    run_id: int
    status: str            # "stopped" (source ended, stopped by the user) or "failed"
    stop_reason: str
    frames_stored: int     # frames committed by this invocation
    dropped_frames: int
    resumed_from: int | None  # the first frame of this invocation when it resumed a run
    latency_s: dict = field(default_factory=dict)  # p50, p95, p99, max of this run (all its samples)


class _Stop(Exception):
    """SIGTERM or Ctrl-C: stop cleanly after the frame in hand."""


def run_monitor(source: str, store_path, config: MeasureConfig, options: MonitorOptions | None = None, *,
                alarms=(), sinks=(), fusion=None, resume: bool = False, stop_event: threading.Event | None = None,
                on_batch=None) -> MonitorResult:
    """Monitor ``source`` into the store at ``store_path`` until the source ends or is stopped.

    Parameters
    ----------
    source : str
        A file (replayed), a folder a camera writes into, ``/dev/videoN`` or a stream URL
        (``udp://``, ``tcp://``, ``rtsp://``, ``http(s)://``, ...).
    store_path : path
        The SQLite store (created if absent).
    config : MeasureConfig
        What to track and how to scale it (the configuration of ``optivib track``).
    options : MonitorOptions
    alarms : sequence of alarm rules (:func:`optivib.monitor.parse_alarms`)
    sinks : sequence of sinks (:func:`optivib.monitor.make_sinks`), given each alarm change after its commit
    fusion : FusionSpec, optional
        Pose sources fused online while the run goes (:mod:`optivib.monitor._poses`): the ``poses``
        table, and ``HALT`` as the alarm ``fusion-halt``.
    resume : bool
        Continue the last run of this source (see the module docstring).
    stop_event : threading.Event, optional
        Set from another thread to stop (as Ctrl-C does).
    on_batch : callable, optional
        ``on_batch(rows_committed)`` after every commit (progress).

    Raises
    ------
    OptivibError
        A source, store or configuration that cannot work, before the run starts; a tracker that
        cannot find its target in the first frames.
    """
    from ._alarms import AlarmEngine, dispatch
    from ._rolling import RollingPeaks

    options = options or MonitorOptions()
    config = config.validate()
    if config.station.log is not None:
        raise OptivibError("--station: the total-station log is read after the recording (optivib track); "
                           "optivib monitor does not take it")
    if config.target.type == "features" and (config.features.group is not False and not config.target.roi):
        raise OptivibError("--target features: grouping by motion needs the whole record; optivib monitor needs "
                           "--roi or --no-group")
    if config.target.pixel_locking:
        raise OptivibError("--pixel-locking: the pixel-locking bias is measured from the whole record (optivib "
                           "track); optivib monitor commits each frame as it comes and stores it uncorrected")
    from ..measure import Scaling

    scaling = Scaling(config)
    from ..track._register import warm_up

    warm_up()  # the compiled kernel loaded before the first frame arrives
    live = LiveSource(source, fps_hz=config.input.fps_hz, realtime=options.realtime,
                      idle_stop_s=options.idle_stop_s, open_timeout_s=options.open_timeout_s, listen=options.listen)
    store = Store(store_path)
    try:
        run_id, start_frame, reference, resumed_from = _open_run(store, live, config, resume)
        tracker = config.tracker(source_name=live.name, whole_record=False)
        poses = None
        if fusion is not None:
            from ._poses import PoseFusion

            done = store.query("SELECT MAX(t_s) FROM poses WHERE run_id = ?", (run_id,))[0][0]
            poses = PoseFusion(fusion, after_t_s=done)
        engine = AlarmEngine(alarms)
        rolling = RollingPeaks(options.window_s, options.hop_s, options.n_peaks)
        loop = _Loop(store, run_id, live, tracker, scaling, engine, rolling, poses, sinks, dispatch, options,
                     on_batch)
        return loop.run(start_frame, reference, resumed_from, stop_event)
    finally:
        store.close()


def _open_run(store: Store, live: LiveSource, config: MeasureConfig, resume: bool):
    """``(run_id, first frame to take from the source, reference frames or None, resumed_from)``."""
    cfg = config.to_dict()
    mine = [r for r in store.runs() if r.source == live.name]
    if resume:
        if not mine:
            raise OptivibError(f"{store.path}: --resume: no run of {live.name} to resume")
        last = mine[-1]
        if last.config != cfg:
            diff = sorted(f"{s}.{k}" for s in cfg for k in cfg[s] if last.config.get(s, {}).get(k) != cfg[s][k])
            raise OptivibError(f"{store.path}: --resume: run {last.run_id} of {live.name} was made with other "
                               f"settings ({', '.join(diff[:3])}); resume it with the same options")
        reference = store.load_reference(last.run_id)
        if not reference:
            raise OptivibError(f"{store.path}: --resume: run {last.run_id} has no reference frames stored "
                               f"(it stopped before tracking started); start a new run")
        done = store.last_frame(last.run_id)
        nxt = reference[-1].index + 1 if done is None else done + 1
        store.reopen_run(last.run_id, f"resumed at frame {nxt}")
        if live.kind in ("stream", "device"):
            t_last = store.query("SELECT MAX(t_utc) FROM samples WHERE run_id = ?", (last.run_id,))[0][0]
            gap = "" if t_last is None else f" of {time.time() - t_last:.1f} s"
            store.add_event(last.run_id, "gap", f"stream resumed as a new segment after a gap{gap}", nxt)
        return last.run_id, nxt, reference, nxt
    if mine and mine[-1].status == "running":
        raise OptivibError(f"{store.path}: run {mine[-1].run_id} of {live.name} did not stop cleanly; continue it "
                           f"with --resume (or use another --store)")
    run_id = store.begin_run(live.name, live.kind, cfg)
    return run_id, config.input.start, None, None


class _Loop:
    def __init__(self, store, run_id, live, tracker, scaling, engine, rolling, poses, sinks, dispatch, options,
                 on_batch):
        self.store, self.run_id, self.live, self.tracker = store, run_id, live, tracker
        self.scaling, self.engine, self.rolling, self.sinks = scaling, engine, rolling, sinks
        self.poses = poses                  # a PoseFusion, when pose sources are configured
        self.dispatch, self.options, self.on_batch = dispatch, options, on_batch
        self.q: queue.Queue = queue.Queue()  # frames bounded by their size, below; events always pass
        self.dropped = 0
        self.dropped_reported = 0
        self.events: list = []
        self.arrival: dict[int, tuple[float, float]] = {}
        self.last_committed = store.last_frame(run_id)
        self.stored = 0
        self.shape = None
        self.targets: list[str] = []        # the targets seen so far
        self.last_frame = None              # (arrival_s, t_s) of the last frame
        self.silence_changes: list = []     # alarm changes while no frame arrives
        self.silence_t = -np.inf            # the time the alarms have been told about without frames

    # -- the reader thread ----------------------------------------------------------------------
    def _reader(self, start_frame: int, t0_utc: float) -> None:
        live, q = self.live, self.q
        wait = live.kind == "file" and not self.options.realtime  # a replay waits; a live source drops
        limit = None
        try:
            for item in live.frames(start_frame, t0_utc):
                if isinstance(item, LiveFrame):
                    if limit is None:
                        limit = max(8, int(self.options.queue_mb * 2 ** 20 // max(item.frame.image.nbytes, 1)))
                    while q.qsize() >= limit:  # (only this thread puts: the size only falls meanwhile)
                        if not wait:
                            self.dropped += 1
                            break
                        if live.stop_event.wait(0.01):
                            return
                    else:
                        q.put(item)
                    continue
                q.put(item)
        except BaseException as exc:  # noqa: BLE001 - the main thread reports it
            q.put(("error", exc))
        finally:
            q.put(None)

    # -- the main loop --------------------------------------------------------------------------
    def run(self, start_frame, reference, resumed_from, stop_event) -> MonitorResult:
        t0_utc = self.store.run(self.run_id).started_utc
        reader = threading.Thread(target=self._reader, args=(start_frame, t0_utc), name="optivib-monitor-reader",
                                  daemon=True)
        if stop_event is not None:
            threading.Thread(target=lambda: (stop_event.wait(), self.live.stop()), daemon=True).start()
        # SIGTERM and Ctrl-C only raise a flag that the loop reads between frames: an exception raised by the
        # handler could land inside a tracker's or a sink's ``except Exception`` and be swallowed (a SIGTERM
        # was once lost that way), or inside a batch's write
        interrupted = []  # (a list, not an Event: a handler must not take a lock that it may interrupt)
        old_handlers = {}
        if threading.current_thread() is threading.main_thread():
            def on_signal(signum, frame):
                interrupted.append(signum)
            for sig in (signal.SIGTERM, signal.SIGINT):
                old_handlers[sig] = signal.signal(sig, on_signal)
        status, reason = "stopped", "source ended"
        started = reference is not None
        warm: list = []
        if started:
            self.shape = np.asarray(reference[0].image).shape
            self.tracker.start(reference)
            self._drop_before_resume()
        reader.start()
        last_flush = time.monotonic()
        try:
            while True:
                if interrupted:
                    raise _Stop()
                try:
                    item = self.q.get(timeout=max(self.options.batch_s / 2, 0.01))
                except queue.Empty:
                    item = "idle"
                if item is None:
                    break
                if isinstance(item, tuple) and item and item[0] == "error":
                    raise item[1]
                if isinstance(item, SourceEvent):
                    self.events.append((item.kind, None, item.detail))
                    if item.kind in ("disconnect", "skipped"):
                        log.warning("%s", item.detail)
                    else:
                        log.info("%s", item.detail)
                    if item.kind == "end":
                        reason = item.detail
                elif isinstance(item, LiveFrame):
                    fr = item.frame
                    if not started:
                        warm.append(fr)
                        self.arrival[fr.index] = (item.arrival_s, item.t_utc)
                        if len(warm) >= max(int(self.tracker.warmup_frames), 1):
                            self._start(warm)
                            started, warm = True, []
                    elif self._check_shape(fr):
                        self.arrival[fr.index] = (item.arrival_s, item.t_utc)
                        self.tracker.step(fr)
                    self.last_frame = (item.arrival_s, fr.t_s)
                elif item == "idle" and started:
                    self._silence()
                now = time.monotonic()
                if started and now - last_flush >= self.options.batch_s:
                    self._flush()
                    last_flush = time.monotonic()
            if not started and warm:
                self._start(warm)
                started = True
        except (KeyboardInterrupt, _Stop):
            status, reason = "stopped", "interrupted"
            self.live.stop()
        except OptivibError as exc:
            status, reason = "failed", str(exc)
            self.live.stop()
            raise
        except BaseException as exc:
            status, reason = "failed", f"{type(exc).__name__}: {exc}"
            self.live.stop()
            raise
        finally:
            try:
                if started and status != "failed":
                    self._flush(final=True)
                elif self.events:
                    self.store.write_batch(self.run_id, None, events=self._take_events())
            finally:
                self.store.close_run(self.run_id, status, reason, dropped_frames=self.dropped)
                for sig, old in old_handlers.items():
                    signal.signal(sig, old)
                reader.join(timeout=5)
                for s in self.sinks:
                    close = getattr(s, "close", None)
                    if close is not None:
                        close()
        row = self.store.query("SELECT latency_p50_s, latency_p95_s, latency_p99_s, latency_max_s FROM runs "
                               "WHERE run_id = ?", (self.run_id,))[0]
        return MonitorResult(self.run_id, status, reason, self.stored, self.dropped, resumed_from,
                             dict(zip(("p50", "p95", "p99", "max"), row)))

    def _start(self, warm) -> None:
        self.shape = np.asarray(warm[0].image).shape
        self.tracker.start(warm)
        self.store.save_reference(self.run_id, warm)
        self.events.append(("tracking", warm[0].index, f"reference from frames {warm[0].index}..{warm[-1].index}"))

    def _drop_before_resume(self) -> None:
        """A resumed tracker re-recorded its reference frames: those samples are already stored."""
        self.tracker.drain()

    def _check_shape(self, fr) -> bool:
        shape = np.asarray(fr.image).shape
        if shape == self.shape:
            return True
        self.events.append(("skipped", fr.index, f"frame {fr.index} has shape {shape}, expected {self.shape}"))
        log.warning("%s: frame %d has shape %s, expected %s; skipped", self.live.name, fr.index, shape, self.shape)
        return False

    def _silence(self) -> None:
        """No frame for a while from a stream or device (down, or its camera stopped): the time, which for
        them is the arrival clock, goes on for the alarms with no valid sample, so that ``lost`` rules
        raise during the outage."""
        if self.last_frame is None or self.tracker.n_recorded or self.live.kind not in ("stream", "device"):
            return
        arrival, t_last = self.last_frame
        idle = time.monotonic() - arrival
        if idle < self.options.batch_s:
            return
        self.silence_t = t_last + idle
        for name in self.targets:
            self.silence_changes += self.engine.update(name, self.silence_t, time.time(), {}, False)

    def _take_events(self) -> list:
        ev = self.events
        self.events = []
        if self.dropped > self.dropped_reported:
            ev.append(("dropped", None, f"{self.dropped - self.dropped_reported} frames dropped (tracking behind "
                                        f"the source); {self.dropped} in this run"))
            self.dropped_reported = self.dropped
        return ev

    def _flush(self, final: bool = False) -> None:
        from ..io._tables import targets_table

        samples = None
        changes: list = []
        peaks_rows: list = []
        pose_rows: list = []
        if self.tracker.n_recorded:
            tracks_list, disps = self.scaling(self.tracker.drain())
            header, cols, _ = targets_table(tracks_list, disps)
            table = dict(zip(header, cols))
            frame = np.asarray(table["frame"], np.int64)
            keep = frame > (-1 if self.last_committed is None else self.last_committed)
            table = {k: np.asarray(v)[keep] for k, v in table.items()}
            frame = frame[keep]
            if frame.size:
                now = time.monotonic()
                arr = np.array([self.arrival.get(int(f), (now, time.time())) for f in frame])
                table["t_utc"] = arr[:, 1]
                table["latency_s"] = now - arr[:, 0]
                samples = table
                changes, peaks_rows = self._alarms_and_peaks(table)
        changes = self.silence_changes + changes
        self.silence_changes = []
        if self.poses is not None:
            pose_rows, pose_changes = self.poses.poll(self.events, final=final)
            changes += pose_changes
        events = self._take_events()
        if samples is None and not events and not changes and not pose_rows:
            return
        n = self.store.write_batch(self.run_id, samples, alarms=changes, events=events, peaks=peaks_rows,
                                   poses=pose_rows)
        if samples is not None:
            self.last_committed = int(samples["frame"].max())
            self.stored += len(np.unique(samples["frame"]))
            for f in np.unique(samples["frame"]).tolist():
                self.arrival.pop(int(f), None)
        if changes:
            self.dispatch(changes, self.sinks)
        if self.on_batch is not None:
            self.on_batch(n)

    def _alarms_and_peaks(self, table):
        changes, peaks_rows = [], []
        targets = np.asarray(table["target"])
        numeric = [k for k in table if k not in ("target", "reason", "frame")]
        unit = "mm" if "dy_mm" in table else "px"
        for name in dict.fromkeys(targets.tolist()):
            if name not in self.targets:
                self.targets.append(name)
            m = targets == name
            t_s, t_utc = table["t_s"][m].astype(float), table["t_utc"][m].astype(float)
            valid = table["valid"][m].astype(bool)
            cols = {k: np.asarray(table[k][m], float) for k in numeric}
            for i in range(t_s.size):
                if t_s[i] <= self.silence_t:  # (a frame held back by the stream: the alarms' time has passed it)
                    continue
                changes += self.engine.update(name, float(t_s[i]), float(t_utc[i]),
                                              {k: float(v[i]) for k, v in cols.items()}, bool(valid[i]))
            for axis in ("dx", "dy"):
                col = f"{axis}_{unit}"
                for wp in self.rolling.add(name, col, t_s, cols[col], valid, unit):
                    for rank, (f, a) in enumerate(zip(wp.f_hz.tolist(), wp.amplitude.tolist())):
                        peaks_rows.append((name, col, wp.t_start_s, wp.t_end_s, rank, f, a, unit))
                    changes += self.engine.update_peaks(name, wp.t_end_s, float(t_utc[-1]), wp.f_hz.tolist(), col)
        return changes, peaks_rows
