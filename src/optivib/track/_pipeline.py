"""One frame pipeline for every tracker: frames decoded once, each handed to every tracker in order.

A tracker is a :class:`FrameTracker`: built with its settings, then

1. :meth:`~FrameTracker.start` with the first ``warmup_frames`` frames (at least one): it finds its
   target(s) in the first frame (or raises :class:`~optivib.OptivibError`), builds its reference
   from all of them and records them;
2. :meth:`~FrameTracker.step` for every later frame, in order;
3. :meth:`~FrameTracker.finish`: its :class:`~optivib.track.Tracks`.

:func:`run_trackers` drives one or several trackers over one pass of a source (with
:func:`optivib.io.open_video`'s ``prefetch`` the decoding runs in its own thread, overlapping the
tracking), checks the frames' shapes, reports progress and whether the source was cut.  A live
source calls the same three methods as its frames arrive.  The per-frame work that every window of
a tracker needs (the 8-bit image and its LK crop, the low-passed region, the template's Jacobians
per sub-pixel phase, :class:`optivib.track._register.PhaseCache`) is done once per frame inside
the tracker and shared by all its targets and points.
"""

from __future__ import annotations

import abc
import functools
from dataclasses import dataclass
from typing import Callable, Iterable, Iterator, Sequence

import numpy as np

from .._errors import OptivibError
from ._frames import first_frame, first_frames, truncation
from ._result import Tracks

__all__ = ["FrameTracker", "Started", "checked_frame", "finish_trackers", "run_trackers", "start_trackers"]


class FrameTracker(abc.ABC):
    """A tracker that takes a recording one frame at a time (see the module docstring)."""

    #: frames :meth:`start` takes (template averaging); fewer when the recording is shorter
    warmup_frames: int = 1
    #: every frame is measured on its own (no template shared across frames): then the record's scatter
    #: about a smooth motion measures the per-frame noise, and may lower sigma as well as raise it
    #: (:func:`optivib.track._locking.correct_pixel_locking`)
    independent_frames: bool = False

    @abc.abstractmethod
    def start(self, frames: Sequence) -> None:
        """Acquire on ``frames[0]``, build the reference from ``frames`` and record them.

        Raises
        ------
        OptivibError
            The target is not found, or the settings do not fit the first frame.
        """

    @abc.abstractmethod
    def step(self, frame) -> None:
        """Record one later frame (an :class:`optivib.io.Frame` with a grey image of the first one's shape)."""

    @abc.abstractmethod
    def finish(self, truncated: bool = False, message: str = "") -> list[Tracks]:
        """The tracks recorded so far, one per target (``truncated``: the source was cut, and why)."""

    def alternatives(self, truncated: bool = False, message: str = "") -> list[Tracks] | None:
        """Other estimates of the same targets and frames (after :meth:`finish`, in its order), of which the
        record chooses (:func:`optivib.track._prefilter.choose_registration`); None: there are none."""
        return None

    @property
    def n_recorded(self) -> int:
        """Frames recorded since :meth:`start` or the last :meth:`drain` (every tracker keeps ``frames``)."""
        return len(self.frames)

    def drain(self) -> list[Tracks]:
        """The tracks of the frames recorded since the last :meth:`drain` (or since :meth:`start`), which
        the tracker then forgets: a live source that runs for days keeps its memory bounded.  Needs at
        least one frame recorded since the last drain."""
        out = self.finish()
        self._forget_recorded()
        return out

    def _forget_recorded(self) -> None:
        raise NotImplementedError(f"{type(self).__name__} cannot be drained")

    # -- splitting a recording among workers (optivib.scaleout) -------------------------------
    #: a recording may be cut into chunks tracked apart: a frame's result depends only on the reference
    #: built by :meth:`start`, the frame, and a small state (:meth:`handover_state`) that the
    #: ``run_in_frames`` frames before a chunk rebuild bit for bit (the run-in's results are dropped)
    splittable: bool = False
    run_in_frames: int = 0
    #: why a tracker that is not splittable is not (said in run.json when a run had to stay serial)
    not_splittable_because: str = "its frames depend on the previous ones beyond a state that can be rebuilt"

    def handover_state(self) -> bytes:
        """Everything that carries from one frame to the next, exactly (bytes compared bit for bit): a
        chunk whose run-in ends in the state the previous chunk ended in has the serial run's results."""
        raise NotImplementedError(f"{type(self).__name__} cannot be split")

    def recorded(self):
        """The per-frame records since :meth:`start` or :meth:`_forget_recorded` (picklable), for
        :meth:`extend_recorded` of the tracker that merges the chunks."""
        raise NotImplementedError(f"{type(self).__name__} cannot be split")

    def extend_recorded(self, records) -> None:
        """Append another tracker's :meth:`recorded` (the frames that follow this tracker's)."""
        raise NotImplementedError(f"{type(self).__name__} cannot be split")


def checked_frame(fr, image_shape: tuple, source_name: str):
    """``fr`` with its image as an array, after checking that its shape is ``image_shape`` (the first frame's).

    Raises
    ------
    OptivibError
        The frame's shape differs, naming the source and the frame.
    """
    from ..io import Frame

    im = np.asarray(fr.image)
    if im.shape != tuple(image_shape):
        raise OptivibError(f"{source_name}: frame {fr.index} has shape {im.shape}, expected {tuple(image_shape)}")
    return fr if im is fr.image else Frame(index=fr.index, t_s=fr.t_s, image=im)


def start_trackers(video: Iterable, trackers: Sequence[FrameTracker], *, source_name: str = "video") -> "Started":
    """Start ``trackers`` on the first frames of ``video`` (their warm-up); the rest of the pass is the
    :class:`Started`'s ``frames`` (see :func:`run_trackers`)."""
    from ..io import Frame

    it, first, img0, total = first_frame(video, source_name)
    n_warm = max(max(int(tr.warmup_frames), 1) for tr in trackers)
    checked = functools.partial(checked_frame, image_shape=img0.shape, source_name=source_name)
    buf = [checked(Frame(index=int(i), t_s=float(t), image=im)) for i, t, im in first_frames(first, img0, it, n_warm)]
    for tr in trackers:
        k = min(max(int(tr.warmup_frames), 1), len(buf))
        tr.start(buf[:k])
        for fr in buf[k:]:
            tr.step(fr)
    return Started(frames=it, checked=checked, done=len(buf), total=total, last_index=int(buf[-1].index),
                   image_shape=tuple(img0.shape))


@dataclass
class Started:
    """What :func:`start_trackers` leaves: the rest of the pass and how far the warm-up went."""

    frames: Iterator            # the frames after the warm-up
    checked: Callable           # frame -> frame, raising if its shape is not the first one's
    done: int                   # frames taken by the warm-up
    total: int | None           # frames of the pass, if known
    last_index: int             # index of the last warm-up frame
    image_shape: tuple

    def step(self, trackers: Sequence[FrameTracker], frames: Iterable | None = None,
             progress: Callable[[int, int | None], None] | None = None) -> None:
        """Step ``trackers`` through ``frames`` (default: the rest of the pass), each frame checked; ``done``
        counts them (the warm-up included)."""
        for fr in self.frames if frames is None else frames:
            fr = self.checked(fr)
            for tr in trackers:
                tr.step(fr)
            self.done += 1
            if progress is not None:
                progress(self.done, self.total)


def finish_trackers(trackers: Sequence[FrameTracker], truncated: bool, message: str, *,
                    correct_locking: bool = True) -> list[list[Tracks]]:
    """Each tracker's :meth:`~FrameTracker.finish`, with the pixel-locking correction (see :func:`run_trackers`)."""
    results = [tr.finish(truncated, message) for tr in trackers]
    if not correct_locking:
        return results
    from ._locking import correct_pixel_locking, log as locking_log, registration_disagreement
    from ._prefilter import CapturedLog, choose_registration

    def corrected(t, tr, disagreement=None):
        return correct_pixel_locking(t, edge_sigma_px=t.settings.get("edge_sigma_px"),
                                     phase_coherence=t.settings.get("edge_phase_coherence"),
                                     lattice_coherence=t.settings.get("edge_phase_coherence_2px"),
                                     lower_sigma=tr.independent_frames, disagreement=disagreement)

    out = []
    for tr, r in zip(trackers, results):
        alts = tr.alternatives(truncated, message)
        if alts is None:
            out.append([corrected(t, tr) for t in r])
            continue
        chosen = []
        for f_raw, u_raw in zip(r, alts):  # the locking messages of the record chosen only
            # the two registrations lock differently: where a small motion hides their locking, their
            # disagreement still shows it
            dis = registration_disagreement(f_raw, u_raw)
            with CapturedLog(locking_log) as said_f:
                f = corrected(f_raw, tr, dis)
            with CapturedLog(locking_log) as said_u:
                u = corrected(u_raw, tr, dis)
            t, use_u = choose_registration(f_raw, u_raw, f, u, dis)
            (said_u if use_u else said_f).replay()
            chosen.append(t)
        out.append(chosen)
    return out


def run_trackers(video: Iterable, trackers: Sequence[FrameTracker], *, source_name: str = "video",
                 progress: Callable[[int, int | None], None] | None = None,
                 correct_locking: bool = True) -> list[list[Tracks]]:
    """Run ``trackers`` over one pass of ``video``; each tracker's :meth:`~FrameTracker.finish`, in order.

    Parameters
    ----------
    video : iterable of :class:`optivib.io.Frame`
        Streamed once; memory does not grow with its length.
    trackers : sequence of FrameTracker
    source_name : str
        Name of the input used in error messages.
    progress : callable, optional
        ``progress(frames_done, frames_total_or_None)``.
    correct_locking : bool, default True
        Remove the record's pixel-locking bias from every result
        (:func:`optivib.track._locking.correct_pixel_locking`); ``settings["pixel_locking"]`` says
        whether it could be measured and what was removed (nothing, unless the motion visits every
        sub-pixel phase, the time spline follows it, and the bias is significant).

    Raises
    ------
    OptivibError
        No frames, a first image that is not grey, a frame whose shape differs from the first one's,
        or what a tracker's :meth:`~FrameTracker.start` raises.
    """
    st = start_trackers(video, trackers, source_name=source_name)
    if progress is not None:
        progress(st.done, st.total)
    st.step(trackers, progress=progress)
    truncated, msg = truncation(video)
    return finish_trackers(trackers, truncated, msg, correct_locking=correct_locking)
