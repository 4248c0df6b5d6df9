"""Online pose fusion: the confidence-weighted fusion with fallback of :func:`optivib.pose.fuse`, sample by
sample as the sources deliver them, deciding each output within ``max_age_s``.

The output times are those of :func:`~optivib.pose.fuse`'s default time base: every time of every
source.  A time ``t`` is decided once every source's availability at ``t`` is known:

* a source with valid samples before and after ``t`` is resampled between them, as offline;
* a source with nothing valid after ``t`` yet is unavailable once the clock (the latest time any
  source has delivered) has passed ``t + max_age_s``: its next valid sample, whenever it comes, is
  more than ``max_gap_s`` after its last one before ``t`` - a dropout, as offline.

So every output is emitted within ``max_age_s`` of source time, and it is the offline result (with
the same ``max_age_s`` and ``max_gap_s``): the decided times are fused by
:func:`~optivib.pose.fuse` itself on the buffered samples around them.  This holds as long as each
source delivers its samples in time order and lags the clock by at most
``max_age_s - max_gap_s`` (default ``max_gap_s = max_age_s / 2``: half the age); a sample that
comes later still serves the outputs not yet emitted.  :meth:`OnlineFusion.finish` decides the
times left at the end as offline does at the end of a record.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._errors import OptivibError
from ._fusion import FusedPose, Weights, fuse
from ._trajectory import Trajectory

__all__ = ["OnlineFusion"]


@dataclass
class _Buffer:
    t: list = field(default_factory=list)
    pos: list = field(default_factory=list)
    quat: list = field(default_factory=list)
    valid: list = field(default_factory=list)
    cov: list = field(default_factory=list)
    last_valid_t: float = -np.inf


class OnlineFusion:
    """Fuse pose sources as their samples arrive (see the module docstring).

    Parameters
    ----------
    names : sequence of str
        The sources, in the order of :func:`~optivib.pose.fuse`'s ``sources``.
    weights : Weights
        As for :func:`~optivib.pose.fuse` (fixed while running: from a calibration window, the
        sources' covariances or given sigmas).
    max_age_s : float
        A source unavailable for longer than this is not used; the latency of every output.
    max_gap_s : float, optional
        A gap between two valid samples of a source longer than this is a dropout (default
        ``max_age_s / 2``; at most ``max_age_s``).
    quality, frame, name
        As for :func:`~optivib.pose.fuse` (``frame``: the frame of the poses).
    """

    def __init__(self, names, weights: Weights, *, max_age_s: float, max_gap_s: float | None = None,
                 quality=None, frame: str = "world", name: str = "fused"):
        if not (np.isfinite(max_age_s) and max_age_s > 0):
            raise OptivibError(f"online fusion: max_age_s {max_age_s!r}: expected a finite time > 0 in s")
        max_gap_s = max_age_s / 2 if max_gap_s is None else float(max_gap_s)
        if not 0 <= max_gap_s <= max_age_s:
            raise OptivibError(f"online fusion: max_gap_s {max_gap_s:g}: expected 0 <= max_gap_s <= max_age_s "
                               f"({max_age_s:g}), so that every output is decided within max_age_s")
        self.names = tuple(names)
        if not self.names or len({n.upper() for n in self.names}) != len(self.names):
            raise OptivibError("online fusion: expected one or more sources with distinct names")
        self.weights, self.max_age_s, self.max_gap_s = weights, float(max_age_s), max_gap_s
        self.quality, self.frame, self.name = quality, frame, name
        self._buf = {n: _Buffer() for n in self.names}
        self._pending: set[float] = set()
        self._clock = -np.inf
        self._last_state: str | None = None
        self._with_cov: bool | None = None

    def add(self, source: str, t_s: float, position_m, quat_xyzw, valid: bool = True, cov=None) -> FusedPose | None:
        """One sample of ``source``; returns the outputs it decided (None when none)."""
        if source not in self._buf:
            raise OptivibError(f"online fusion: unknown source {source!r} (expected one of {', '.join(self.names)})")
        b = self._buf[source]
        t = float(t_s)
        if b.t and not t > b.t[-1]:
            raise OptivibError(f"online fusion: {source}: sample at {t:g} s is not after the previous one "
                               f"({b.t[-1]:g} s); a source delivers in time order")
        if self._with_cov is None:
            self._with_cov = cov is not None
        elif self._with_cov != (cov is not None):
            raise OptivibError(f"online fusion: {source}: every sample needs a covariance, or none does")
        # the sample checked and normalised as every trajectory is (a non-finite pose or a non-unit quaternion
        # is invalid), so that it enters the fusion as it would from a file
        one = Trajectory.from_arrays([t], [position_m], [quat_xyzw], valid=[bool(valid)])
        ok = bool(one.valid[0])
        b.t.append(t)
        b.pos.append(one.position_m[0])
        b.quat.append(one.quat_xyzw[0])
        b.valid.append(ok)
        b.cov.append(None if cov is None else np.asarray(cov, float).reshape(6, 6))
        if ok:
            b.last_valid_t = t
        self._pending.add(t)
        self._clock = max(self._clock, t)
        return self._emit(final=False)

    def finish(self) -> FusedPose | None:
        """Decide the remaining times as at the end of a record (no source delivers any more)."""
        return self._emit(final=True)

    # -- deciding -------------------------------------------------------------------------------
    def _decided(self, t: float) -> bool:
        if self._clock >= t + self.max_age_s:
            return True
        return all(b.last_valid_t >= t for b in self._buf.values())

    def _emit(self, final: bool) -> FusedPose | None:
        ready = sorted(t for t in self._pending if final or self._decided(t))
        if not ready:
            return None
        self._pending.difference_update(ready)
        sources = [self._trajectory(n) for n in self.names]
        out = fuse(sources, weights=self.weights, t_s=np.array(ready), max_age_s=self.max_age_s,
                   max_gap_s=self.max_gap_s, quality=self.quality, name=self.name)
        states = [str(s) for s in out.state]
        prev = [self._last_state] + states[:-1]
        trans = [(float(t), p, s) for t, p, s in zip(ready, prev, states) if p is not None and p != s]
        self._last_state = states[-1]
        self._prune(min(self._pending) if self._pending else self._clock)
        return FusedPose(traj=out.traj, state=out.state, sources_used=out.sources_used, variance=out.variance,
                         transitions=trans, names=out.names, weights=out.weights)

    def _trajectory(self, name: str) -> Trajectory:
        b = self._buf[name]
        n = len(b.t)
        cov = None
        if self._with_cov:
            cov = np.stack(b.cov) if n else np.zeros((0, 6, 6))
        return Trajectory(t_s=np.array(b.t, float), position_m=np.array(b.pos, float).reshape(n, 3),
                          quat_xyzw=np.array(b.quat, float).reshape(n, 4), valid=np.array(b.valid, bool),
                          reason=np.where(np.array(b.valid, bool), "ok", "invalid").astype(object),
                          frame=self.frame, name=name, cov=cov)

    def _prune(self, t_keep: float) -> None:
        """Forget samples no undecided time can need: keep, per source, the last valid sample before
        ``t_keep - max_age_s - max_gap_s`` and everything after."""
        horizon = t_keep - self.max_age_s - self.max_gap_s
        for b in self._buf.values():
            old = [i for i, t in enumerate(b.t) if t < horizon]
            if not old:
                continue
            keep_from = old[-1] + 1
            valid_before = [i for i in old if b.valid[i]]
            if valid_before:
                keep_from = valid_before[-1]
            for lst in (b.t, b.pos, b.quat, b.valid, b.cov):
                del lst[:keep_from]
