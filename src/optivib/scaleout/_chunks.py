"""One recording cut into chunks tracked on a Dask cluster, with the serial run's results.

Every frame is registered against the reference built by the tracker's warm-up, never the previous
frame, so stretches of the recording can be tracked apart once the reference exists:

1. The warm-up (:func:`optivib.track.start_trackers`) runs here; the started tracker is sent to
   the workers once.
2. The frames after it are cut into chunks; each chunk but the first starts ``run_in_frames``
   after a key frame (:func:`optivib.io.frame_index`).  A worker seeks to that key frame, decodes
   forward (each frame's time stamp checked against the index), tracks the run-in frames to rebuild
   the tracker's frame-to-frame state (:meth:`~optivib.track.FrameTracker.handover_state`: the
   rounded start of the next registration, the lost/found state), drops them and tracks its chunk.
3. The chunks are taken in order.  A chunk is the serial run's if its run-in ended in the state
   the previous chunk ended in, bit for bit; otherwise (e.g. it starts while the marker is hidden
   and the run-in cannot know for how long) it is tracked again from the previous chunk's final
   tracker, and ``run.json`` lists it under ``repaired``.
4. The records are merged in frame order into the started tracker, which finishes as in a serial
   run (the residual test over the record, the pixel-locking correction).

A tracker whose frames depend on the previous ones beyond such a state (``FrameTracker.splittable``
false: the features tracker's reference updates, the circles' identity prediction), a source
without a frame index (a file that cannot be seeked frame-accurately) and a recording too short to
split run serially here, and ``run.json`` says why.  A worker that dies mid-chunk has its chunk
retried on another (Dask's scheduler); a worker that cannot seek makes the run serial, with a warning.
"""

from __future__ import annotations

import logging
import pickle
import uuid
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .._errors import OptivibError
from ..track import FrameTracker
from ..track._frames import truncation
from ..track._pipeline import checked_frame, finish_trackers, start_trackers
from ._cluster import n_workers

__all__ = ["ChunkPlan", "plan_chunks", "track_on_cluster"]

log = logging.getLogger(__name__)

#: fewest frames per chunk worth a task (opening the file, seeking, the run-in)
MIN_CHUNK_FRAMES = 200
#: chunks per worker: balances uneven chunks and bounds what a lost worker costs
CHUNKS_PER_WORKER = 3


@dataclass(frozen=True)
class ChunkPlan:
    """Chunks ``[start, stop)`` of the frames after the warm-up, and where each one's run-in starts."""

    run_in_start: tuple[int, ...]
    start: tuple[int, ...]
    stop: tuple[int | None, ...]

    def __len__(self) -> int:
        return len(self.start)


def plan_chunks(first: int, end: int, key_frames: np.ndarray, run_in: int, n_chunks: int,
                last_stop: int | None = None) -> ChunkPlan:
    """Cut the frames ``first <= index < end`` into at most ``n_chunks`` chunks of at least
    :data:`MIN_CHUNK_FRAMES` frames, near equal in length.  The first chunk starts at ``first``
    without a run-in (the tracker's state there is exact); every other one ``run_in`` frames after a
    key frame, where its run-in starts.  The last one's ``stop`` is ``last_stop`` (None: to the end of
    the source, which then says whether it was cut short)."""
    n = end - first
    n_chunks = int(max(1, min(n_chunks, n // MIN_CHUNK_FRAMES)))
    keys = np.asarray(key_frames, np.int64)
    cuts = keys + run_in
    cuts = cuts[(keys > first) & (cuts - first >= MIN_CHUNK_FRAMES) & (end - cuts >= MIN_CHUNK_FRAMES)]
    chosen: list[int] = []
    for k in range(1, n_chunks):
        if cuts.size == 0:
            break
        want = first + k * n / n_chunks
        c = int(cuts[np.argmin(np.abs(cuts - want))])
        if (not chosen or c - chosen[-1] >= MIN_CHUNK_FRAMES) and c not in chosen:
            chosen.append(c)
    starts = [first, *chosen]
    return ChunkPlan(run_in_start=(first, *(c - run_in for c in chosen)), start=tuple(starts),
                     stop=(*chosen, last_stop))


@dataclass
class _ChunkResult:
    start: int
    stop: int | None
    state_start: bytes
    state_end: bytes
    records: object
    frames: list[int]
    tracker: bytes              # the tracker after the chunk (its records dropped): a repair starts from it
    truncated: bool = False
    message: str = ""
    skipped: list = field(default_factory=list)


def _track_chunk(tracker_bytes: bytes, source, video_options: dict, seek_index, run_in_start: int,
                 start: int, stop: int | None, image_shape: tuple) -> _ChunkResult:
    """On a worker: track the frames ``[start, stop)`` after a run-in from ``run_in_start``."""
    from ..io import open_video

    tracker: FrameTracker = pickle.loads(tracker_bytes)  # a fresh copy: tasks on one worker share its data
    tracker._forget_recorded()  # the frames before the chunk are the driver's
    video = open_video(source, start=run_in_start, stop=stop, prefetch=2, decoder_threads=1, seek_index=seek_index,
                       **video_options)
    state_start = tracker.handover_state() if run_in_start >= start else None
    frames: list[int] = []
    with video:
        for fr in video:
            fr = checked_frame(fr, image_shape, video.path)
            if state_start is None and fr.index >= start:
                state_start = tracker.handover_state()
                tracker._forget_recorded()
            tracker.step(fr)
            if fr.index >= start:
                frames.append(int(fr.index))
        truncated, message = truncation(video)
        skipped = [s for s in video.skipped_frames if s[0] >= start]
    if state_start is None:  # the source ended inside the run-in
        state_start = tracker.handover_state()
        tracker._forget_recorded()
    records = tracker.recorded()
    state_end = tracker.handover_state()
    tracker._forget_recorded()
    return _ChunkResult(start=start, stop=stop, state_start=state_start, state_end=state_end, records=records,
                        frames=frames, tracker=pickle.dumps(tracker, protocol=pickle.HIGHEST_PROTOCOL),
                        truncated=truncated, message=message, skipped=skipped)


def track_on_cluster(client, video, tracker: FrameTracker, *, source, video_options: dict,
                     source_name: str = "video", progress: Callable[[int, int | None], None] | None = None,
                     correct_locking: bool = True):
    """Track ``video`` (an opened :class:`optivib.io.VideoSource` of ``source``) on the cluster of
    ``client``: ``(tracks, record, skipped_frames, truncated, truncation_message)``, the tracks being
    what :func:`optivib.track.run_trackers` returns for ``[tracker]`` (see the module docstring) and
    ``record`` what ``run.json`` says about the run (``parallel``).

    ``video_options`` are the :func:`optivib.io.open_video` options the workers open ``source``
    with (``fps_hz``).

    Raises
    ------
    OptivibError
        What a serial run raises; a chunk that failed on the cluster (after Dask's retries).
    """
    import os

    from ..io import frame_index

    # the workers may run elsewhere (another working folder, another machine on a shared file system)
    source = [os.path.abspath(p) for p in source] if isinstance(source, (list, tuple)) else os.path.abspath(source)
    record: dict = {"mode": "serial"}
    why = None
    index = None
    kind = getattr(video, "kind", "frames")
    if not tracker.splittable:
        why = f"the {type(tracker).__name__}: {tracker.not_splittable_because}"
    elif kind == "container":
        try:
            index = frame_index(video.path)
        except OptivibError as exc:
            why = str(exc)
            log.warning("%s; tracking serially", why)
    elif kind not in ("images", "npy"):
        why = "the source is a stream of frames, not a file that can be read from any frame"
    started = start_trackers(video, [tracker], source_name=source_name)
    if progress is not None:
        progress(started.done, started.total)
    first = started.last_index + 1
    end = (index.n_frames if index is not None else (video.start + video.n_frames if video.n_frames else None))
    if video.stop is not None and end is not None:
        end = min(end, video.stop)
    plan = None
    if why is None and end is not None:
        key_frames = index.key_frames if index is not None else np.arange(end, dtype=np.int64)
        plan = plan_chunks(first, end, key_frames, tracker.run_in_frames, CHUNKS_PER_WORKER * n_workers(client),
                           last_stop=video.stop)
        if len(plan) < 2:
            why = f"{end - first} frames after the warm-up: too few to split (chunks of {MIN_CHUNK_FRAMES}+)"
            plan = None
    if plan is None:
        record["why"] = why
        started.step([tracker], progress=progress)
        truncated, msg = truncation(video)
        return (finish_trackers([tracker], truncated, msg, correct_locking=correct_locking)[0], record,
                list(video.skipped_frames), truncated, msg)
    close = getattr(started.frames, "close", None)
    if close is not None:
        close()  # the serial pass stops after the warm-up
    chunks = _run_chunks(client, tracker, plan, source, video_options, index, started.image_shape, progress,
                         started.done, started.total)
    if isinstance(chunks, str):  # a worker could not seek: serial, from the state after the warm-up
        log.warning("%s; tracking serially", chunks)
        record["why"] = chunks
        from ..io import open_video

        rest = open_video(source, start=first, stop=video.stop, prefetch=4, **video_options)
        with rest:
            started.step([tracker], rest, progress=progress)
            truncated, msg = truncation(rest)
            skipped = list(video.skipped_frames) + list(rest.skipped_frames)
        return finish_trackers([tracker], truncated, msg, correct_locking=correct_locking)[0], record, skipped, \
            truncated, msg
    results, repaired = chunks
    skipped = list(video.skipped_frames)
    truncated, msg = False, ""
    for res in results:
        tracker.extend_recorded(res.records)
        skipped += res.skipped
        if res.truncated:  # the serial run stops where the decoder failed: so does the merge
            truncated, msg = True, res.message
            break
    record = {"mode": "chunks", "workers": n_workers(client), "chunks": [[c.start, c.stop] for c in results],
              "run_in_frames": int(tracker.run_in_frames), "repaired": repaired,
              "scheduler": client.scheduler.address}
    return finish_trackers([tracker], truncated, msg, correct_locking=correct_locking)[0], record, skipped, \
        truncated, msg


def _chunk_result(future, k: int, plan: ChunkPlan, source) -> _ChunkResult | str:
    """The result of chunk ``k``'s task; a string saying why when a worker could not read the source
    (an :class:`OptivibError` there: the caller tracks serially).

    Raises
    ------
    OptivibError
        The task failed on the cluster (a worker killed after Dask's retries, a lost scheduler, ...).
    """
    try:
        return future.result()
    except OptivibError as exc:
        return f"chunk {k} (from frame {plan.start[k]}): {exc}"
    except Exception as exc:
        raise OptivibError(f"{source}: chunk {k} (frames {plan.start[k]}-"
                           f"{'end' if plan.stop[k] is None else plan.stop[k] - 1}) failed on the cluster "
                           f"({type(exc).__name__}: {' '.join(str(exc).split())[:200]})") from None


def _run_chunks(client, tracker: FrameTracker, plan: ChunkPlan, source, video_options, index, image_shape,
                progress, done: int, total):
    """The chunks' results in order (each the serial run's) and the chunks tracked again; or a string
    saying why the recording cannot be split (a worker could not seek it)."""
    from distributed import as_completed

    payload = pickle.dumps(tracker, protocol=pickle.HIGHEST_PROTOCOL)
    tag = uuid.uuid4().hex[:8]
    [tracker_f] = client.scatter([payload], broadcast=True, hash=False)
    [index_f] = client.scatter([index], broadcast=True, hash=False)
    futures = {}
    for k in range(len(plan)):
        f = client.submit(_track_chunk, tracker_f, source, video_options, index_f, plan.run_in_start[k],
                          plan.start[k], plan.stop[k], image_shape, key=f"optivib-chunk-{k}-{tag}", pure=False)
        futures[f] = k
    results: dict[int, _ChunkResult] = {}
    try:
        for f in as_completed(list(futures), loop=client.loop):
            k = futures[f]
            res = _chunk_result(f, k, plan, source)
            if isinstance(res, str):
                return res
            results[k] = res
            done += len(res.frames)
            if progress is not None:
                progress(done, total)
    finally:
        for f in futures:
            f.cancel()
    out, repaired = [results[0]], []
    for k in range(1, len(plan)):
        prev = out[-1]
        if prev.truncated:
            break
        res = results[k]
        if res.state_start != prev.state_end:
            # the run-in did not reach the serial run's state: track the chunk again from where the
            # previous one ended, without a run-in
            res = _chunk_result(client.submit(_track_chunk, prev.tracker, source, video_options, index_f,
                                              plan.start[k], plan.start[k], plan.stop[k], image_shape,
                                              key=f"optivib-repair-{k}-{tag}", pure=False), k, plan, source)
            if isinstance(res, str):
                return res
            repaired.append(k)
            log.info("%s: chunk %d tracked again from the end of chunk %d (its run-in ended in another state)",
                     source, k, k - 1)
        out.append(res)
    return out, repaired
