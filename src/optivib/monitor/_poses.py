"""Pose sources fused online while ``optivib monitor`` runs (the ``fusion`` section of ``monitor.yaml``).

Each source is a TUM trajectory file that its producer keeps appending to (``t tx ty tz qx qy qz qw``
per line, what ORB-SLAM writes; scalar-last quaternions): the monitor reads the complete new lines
as they appear and feeds them, merged in time order, to :class:`optivib.pose.OnlineFusion` with the
given per-DOF sigmas.  The fused poses go to the store's ``poses`` table, and entering or leaving
``HALT`` (no source available) is an alarm like any other (rule ``fusion-halt``, kind ``halt``)::

    fusion:
      sources:
        - {name: slam, tum: /run/slam/poses.txt}
        - {name: marker, tum: /run/mocap/tip.txt}
      sigmas: {slam: [0.004, 0.006, 0.002, 0.005, 0.004, 0.009], marker: [0.002, 0.0025, 0.003, 0.014, 0.01, 0.017]}
      max_age_s: 0.2
      max_gap_s: 0.1
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._errors import OptivibError

__all__ = ["FusionSpec", "parse_fusion", "PoseFusion"]

_KEYS = {"sources", "sigmas", "max_age_s", "max_gap_s"}


@dataclass(frozen=True)
class FusionSpec:
    """The checked ``fusion`` section: sources ``(name, path)``, sigmas per source (6, m and rad)."""

    sources: tuple
    sigmas: dict
    max_age_s: float
    max_gap_s: float | None


def parse_fusion(item, where: str) -> FusionSpec | None:
    """The ``fusion`` section of ``monitor.yaml`` (None: no fusion), every key checked."""
    if item is None:
        return None
    if not isinstance(item, dict):
        raise OptivibError(f"{where}: fusion: expected a mapping with keys {', '.join(sorted(_KEYS))}")
    bad = sorted(set(map(str, item)) - _KEYS)
    if bad:
        raise OptivibError(f"{where}: unknown key fusion.{bad[0]} (expected one of {', '.join(sorted(_KEYS))})")
    srcs = item.get("sources")
    if not isinstance(srcs, list) or not srcs:
        raise OptivibError(f"{where}: fusion.sources: expected a list of {{name, tum}} mappings")
    sources = []
    for i, s in enumerate(srcs):
        if not isinstance(s, dict) or set(s) != {"name", "tum"} or not isinstance(s["name"], str) \
                or not isinstance(s["tum"], str):
            raise OptivibError(f"{where}: fusion.sources[{i}]: expected {{name: NAME, tum: FILE}}, got {s!r}")
        sources.append((s["name"], s["tum"]))
    names = [n for n, _ in sources]
    if len({n.upper() for n in names}) != len(names):
        raise OptivibError(f"{where}: fusion.sources: source names must differ")
    sig = item.get("sigmas")
    if not isinstance(sig, dict) or set(sig) != set(names):
        raise OptivibError(f"{where}: fusion.sigmas: expected 6 standard deviations (m, m, m, rad, rad, rad) for "
                           f"each of {', '.join(names)}")
    sigmas = {}
    for n in names:
        v = sig[n]
        if not (isinstance(v, list) and len(v) == 6 and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                                             and math.isfinite(x) and x > 0 for x in v)):
            raise OptivibError(f"{where}: fusion.sigmas.{n}: expected 6 positive numbers (m, m, m, rad, rad, rad)")
        sigmas[n] = [float(x) for x in v]
    age = item.get("max_age_s")
    if isinstance(age, bool) or not isinstance(age, (int, float)) or not (math.isfinite(age) and age > 0):
        raise OptivibError(f"{where}: fusion.max_age_s: expected a time > 0 in s, got {age!r}")
    gap = item.get("max_gap_s")
    if gap is not None and (isinstance(gap, bool) or not isinstance(gap, (int, float)) or not 0 <= gap <= age):
        raise OptivibError(f"{where}: fusion.max_gap_s: expected a time in [0, max_age_s] s, got {gap!r}")
    return FusionSpec(tuple(sources), sigmas, float(age), None if gap is None else float(gap))


class _Tail:
    """The complete lines appended to a TUM file since the last look."""

    def __init__(self, name: str, path: str):
        self.name, self.path = name, Path(path)
        self.offset, self.line, self.rest = 0, 0, b""
        self.last_t = -math.inf

    def poll(self, events: list) -> list:
        try:
            with open(self.path, "rb") as f:
                f.seek(self.offset)
                data = f.read()
        except FileNotFoundError:
            return []
        except OSError as exc:
            events.append(("skipped", None, f"{self.path}: cannot read ({exc.strerror or exc})"))
            return []
        self.offset += len(data)
        data = self.rest + data
        *lines, self.rest = data.split(b"\n")
        out = []
        for raw in lines:
            self.line += 1
            text = raw.decode("utf-8", "replace").strip()
            if not text or text.startswith("#"):
                continue
            try:
                v = [float(x) for x in text.split()]
            except ValueError:
                v = []
            if len(v) != 8 or not v[0] > self.last_t:
                events.append(("skipped", None, f"{self.path}:{self.line}: expected 't tx ty tz qx qy qz qw' with "
                                                f"increasing t; line skipped"))
                continue
            self.last_t = v[0]
            # (a nan pose or a non-unit quaternion is made an invalid sample by the fusion, as from a file)
            out.append((v[0], self.name, np.array(v[1:4]), np.array(v[4:8]), True))
        return out


class PoseFusion:
    """The ``fusion`` section at work: tails the sources, fuses online, yields store rows and alarms."""

    def __init__(self, spec: FusionSpec, after_t_s: float | None = None):
        from ..pose import OnlineFusion, Weights

        names = [n for n, _ in spec.sources]
        for _, p in spec.sources:
            if not os.path.exists(os.path.dirname(os.path.abspath(p))):
                raise OptivibError(f"{p}: fusion source folder does not exist")
        self.spec = spec
        self.tails = [_Tail(n, p) for n, p in spec.sources]
        self.fusion = OnlineFusion(names, Weights.from_sigmas(names, [spec.sigmas[n] for n in names]),
                                   max_age_s=spec.max_age_s, max_gap_s=spec.max_gap_s)
        self.after = -math.inf if after_t_s is None else float(after_t_s)  # a resumed run: stored up to here
        self.halted = False

    def poll(self, events: list, final: bool = False):
        """``(pose rows, alarm changes)`` decided since the last call (``final``: the run ends)."""
        samples = sorted((s for t in self.tails for s in t.poll(events)), key=lambda s: s[0])
        outs = [self.fusion.add(name, t, p, q, ok) for t, name, p, q, ok in samples]
        if final:
            outs.append(self.fusion.finish())
        rows, changes = [], []
        for out in outs:
            if out is None:
                continue
            rows_out, ch = self._rows(out)
            rows += rows_out
            changes += ch
        return rows, changes

    def _rows(self, out):
        import time

        from ._alarms import AlarmChange

        rows, changes = [], []
        sig = out.sigma
        for k in range(out.t_s.size):
            t = float(out.t_s[k])
            if t <= self.after:
                continue
            state = str(out.state[k])
            p, q = out.traj.position_m[k], out.traj.quat_xyzw[k]
            used = ",".join(n for n, u in zip(out.names, out.sources_used[k]) if u)
            rows.append((t, *p.tolist(), *q.tolist(), state, *sig[k].tolist(), used))
            halt = state == "HALT"
            if halt != self.halted:
                self.halted = halt
                changes.append(AlarmChange(
                    t_s=t, t_utc=time.time(), target="fused", rule="fusion-halt", kind="halt",
                    state="raised" if halt else "cleared", value=float(out.sources_used[k].sum()), threshold=1.0,
                    message=("fusion-halt raised: no pose source available (HALT)" if halt else
                             f"fusion-halt cleared: {state} ({used})")))
        return rows, changes
