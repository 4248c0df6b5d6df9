"""Alarm rules on live tracking results, and the sinks that deliver their changes.

A monitoring loop feeds every tracked sample to an :class:`AlarmEngine` (and,
now and then, the peak frequencies of a recent window); the engine returns an
:class:`AlarmChange` each time a rule is *raised* or *cleared*, and
:func:`dispatch` hands the changes to sinks (log, webhook, command) that never
block the loop.

Rule kinds (from the ``alarms:`` list of a YAML config, see :func:`parse_alarms`):

``threshold``
    ``column`` with ``above: a`` (raised while ``value > a``) or ``below: b``
    (raised while ``value < b``).

    *Hold*: with ``hold_s > 0`` the condition must hold on every sample for
    ``hold_s`` before the rule is raised; the time is counted from the first
    sample that met it (sample times ``t_s``), so with ``hold_s = 0.05`` at
    100 Hz the rule is raised on the 6th consecutive sample above ``a``.  A
    sample that does not meet the condition resets the pending hold.

    *Hysteresis*: once raised, the rule is cleared only when ``value <
    clear_below`` (``above`` rules; default ``clear_below = above``) or
    ``value > clear_above`` (``below`` rules; default ``clear_above =
    below``), held for ``clear_hold_s`` (default 0) in the same way.  A value
    between ``clear_below`` and ``above`` changes nothing, so a signal that
    hovers around the threshold raises one alarm, not one per crossing.

    A missing or non-finite value, or a sample flagged invalid, carries no
    information: it neither raises nor clears, and it resets a pending hold.

``peak_shift``
    ``peak_near_hz`` and ``shift_pct_above``: of the spectral peaks passed to
    :meth:`AlarmEngine.update_peaks`, only those within ``search_pct``
    (default 20) % of ``peak_near_hz`` count; the nearest of them to
    ``peak_near_hz`` is compared with it.  Raised when it differs by more
    than ``shift_pct_above`` %, cleared when it is back within.  No peak in
    the band changes nothing, unless ``missing_is_alarm: true`` (then it
    raises, with value NaN).

``lost``
    ``invalid_for_s``: raised when the target has had no valid sample for
    ``invalid_for_s`` (sample times ``t_s``, counted from the last valid
    sample, or from the first sample fed when none was valid yet); cleared by
    the next valid sample.  The loop must keep feeding samples (``valid=False``
    with no values) while frames fail for this rule to notice.

Each rule is raised at most once per excursion and cleared exactly once.
"""

from __future__ import annotations

import base64
import dataclasses
import http.client
import json
import logging
import math
import numbers
import os
import queue
import subprocess
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import ClassVar, Protocol

import numpy as np

from .._errors import OptivibError

__all__ = [
    "AlarmChange",
    "AlarmEngine",
    "AlarmRule",
    "CommandSink",
    "CommandSinkSpec",
    "LogSink",
    "LogSinkSpec",
    "LostRule",
    "PeakShiftRule",
    "Sink",
    "SinkSpec",
    "ThresholdRule",
    "WebhookSink",
    "WebhookSinkSpec",
    "dispatch",
    "make_sinks",
    "parse_alarms",
    "parse_sinks",
    "redact_url",
]

_LOG = logging.getLogger(__name__)

#: sample times are floats: a hold of 0.05 s at 100 Hz is reached after 5 intervals despite rounding
_EPS_S = 1e-9


# ----------------------------------------------------------------------------------------------------------------------
# rules


@dataclass(frozen=True)
class ThresholdRule:
    """Raised while ``column`` is beyond ``level`` (held ``hold_s``), cleared past ``clear_level``.

    Attributes
    ----------
    name, target : str
        Rule name (unique) and the target it watches.
    column : str
        Value key of :meth:`AlarmEngine.update`, e.g. ``"dy_mm"``.
    direction : {"above", "below"}
        ``"above"``: raised while ``value > level``, cleared when ``value < clear_level``;
        ``"below"``: raised while ``value < level``, cleared when ``value > clear_level``.
    level : float
        ``above`` / ``below`` of the config.
    clear_level : float
        ``clear_below`` / ``clear_above`` of the config (``<= level`` resp. ``>= level``).
    hold_s, clear_hold_s : float
        How long the raise / clear condition must hold before the change, s (0: at once).
    """

    name: str
    target: str
    column: str
    direction: str
    level: float
    clear_level: float
    hold_s: float = 0.0
    clear_hold_s: float = 0.0
    kind: ClassVar[str] = "threshold"

    def exceeds(self, value: float) -> bool:
        """True if ``value`` meets the raise condition."""
        return value > self.level if self.direction == "above" else value < self.level

    def recovered(self, value: float) -> bool:
        """True if ``value`` meets the clear condition (past the hysteresis level)."""
        return value < self.clear_level if self.direction == "above" else value > self.clear_level


@dataclass(frozen=True)
class PeakShiftRule:
    """Raised when the peak nearest ``peak_near_hz`` moved by more than ``shift_pct_above`` %.

    Attributes
    ----------
    name, target : str
        Rule name (unique) and the target it watches.
    peak_near_hz : float
        Reference frequency, Hz.
    shift_pct_above : float
        Largest accepted deviation from ``peak_near_hz``, % of it.
    search_pct : float
        Only peaks within this many % of ``peak_near_hz`` count (> ``shift_pct_above``).
    column : str
        Series whose peaks are meant (the caller passes it to :meth:`AlarmEngine.update_peaks`).
    missing_is_alarm : bool
        Raise (with value NaN) when no peak lies in the search band.
    """

    name: str
    target: str
    peak_near_hz: float
    shift_pct_above: float
    search_pct: float = 20.0
    column: str = "dy_px"
    missing_is_alarm: bool = False
    kind: ClassVar[str] = "peak_shift"


@dataclass(frozen=True)
class LostRule:
    """Raised when ``target`` has had no valid sample for ``invalid_for_s``, cleared by the next valid one.

    Attributes
    ----------
    name, target : str
        Rule name (unique) and the target it watches.
    invalid_for_s : float
        Longest accepted time without a valid sample, s.
    """

    name: str
    target: str
    invalid_for_s: float
    kind: ClassVar[str] = "lost"


AlarmRule = ThresholdRule | PeakShiftRule | LostRule


class _Invalid(Exception):
    """A config value is wrong; the message names the key (the caller adds where it is)."""


_REQUIRED = object()
_COMMON_KEYS = ("name", "target")
#: kind -> (keys that select the kind, every key of the kind besides name and target)
_KIND_KEYS = {
    "threshold": (("above", "below"),
                  ("column", "above", "below", "hold_s", "clear_below", "clear_above", "clear_hold_s")),
    "peak_shift": (("peak_near_hz", "shift_pct_above"),
                   ("peak_near_hz", "shift_pct_above", "search_pct", "column", "missing_is_alarm")),
    "lost": (("invalid_for_s",), ("invalid_for_s",)),
}
_ALL_KEYS = sorted(set(_COMMON_KEYS).union(*(keys for _, keys in _KIND_KEYS.values())))


def _check_number(key: str, value, *, minimum: float | None = None, strict: bool = False, what: str = "") -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise _Invalid(f"{key} {value!r}: expected {what or 'a number'}")
    v = float(value)
    if not math.isfinite(v) or (minimum is not None and (v <= minimum if strict else v < minimum)):
        raise _Invalid(f"{key} {value!r}: expected {what or 'a finite number'}")
    return v


def _check_int(key: str, value, minimum: int) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < minimum:
        raise _Invalid(f"{key} {value!r}: expected an integer >= {minimum}")
    return int(value)


def _check_str(key: str, value) -> str:
    if not isinstance(value, str) or not value.strip():
        raise _Invalid(f"{key} {value!r}: expected a non-empty string")
    return value


def _get(item: Mapping, key: str, default=_REQUIRED):
    if key in item:
        return item[key]
    if default is _REQUIRED:
        raise _Invalid(f"missing key {key!r}")
    return default


def parse_alarms(items, where: str) -> tuple[AlarmRule, ...]:
    """Alarm rules from the ``alarms:`` list of a config.

    Parameters
    ----------
    items : list of mapping or None
        One mapping per rule: ``name``, ``target`` and the keys of one rule
        kind (see the module docstring).  None: no rules.
    where : str
        Where the list comes from (a file name), for the error messages.

    Returns
    -------
    tuple of ThresholdRule, PeakShiftRule or LostRule

    Raises
    ------
    OptivibError
        ``"<where>: alarms[<i>] (<name>): <what is wrong, naming the key>"``: an
        unknown or missing key, a wrong type (a bool is not a number), both
        ``above`` and ``below``, keys of two kinds, a duplicate name.

    Examples
    --------
    >>> parse_alarms([{"name": "tip-high", "target": "marker", "column": "dy_mm", "above": 5}], "run.yaml")
    (ThresholdRule(name='tip-high', target='marker', column='dy_mm', direction='above', level=5.0, clear_level=5.0,
                   hold_s=0.0, clear_hold_s=0.0),)
    >>> parse_alarms([{"name": "lost", "target": "marker", "invalid_for_s": True}], "run.yaml")
    Traceback (most recent call last):
    optivib._errors.OptivibError: run.yaml: alarms[0] (lost): invalid_for_s True: expected a time > 0 in s
    """
    if items is None:
        return ()
    if not isinstance(items, (list, tuple)):
        raise OptivibError(f"{where}: alarms: expected a list of rules, got {type(items).__name__}")
    rules: list[AlarmRule] = []
    first_index: dict[str, int] = {}
    for i, item in enumerate(items):
        name = item.get("name") if isinstance(item, Mapping) else None
        label = f"alarms[{i}] ({name})" if isinstance(name, str) and name.strip() else f"alarms[{i}]"
        try:
            rule = _parse_rule(item)
        except _Invalid as exc:
            raise OptivibError(f"{where}: {label}: {exc}") from None
        if rule.name in first_index:
            raise OptivibError(f"{where}: {label}: name {rule.name!r} is already used by "
                               f"alarms[{first_index[rule.name]}]; expected unique names")
        first_index[rule.name] = i
        rules.append(rule)
    return tuple(rules)


def _parse_rule(item) -> AlarmRule:
    if not isinstance(item, Mapping):
        raise _Invalid(f"expected a mapping with name, target and the keys of one rule kind, got {type(item).__name__}")
    unknown = [k for k in item if k not in _ALL_KEYS]
    if unknown:
        raise _Invalid(f"unknown key {unknown[0]!r} (expected {', '.join(_ALL_KEYS)})")
    name = _check_str("name", _get(item, "name"))
    target = _check_str("target", _get(item, "target"))
    present = [(kind, next(k for k in selecting if k in item))
               for kind, (selecting, _) in _KIND_KEYS.items() if any(k in item for k in selecting)]
    if not present:
        raise _Invalid("missing key: expected 'above' or 'below' (threshold), 'peak_near_hz' and 'shift_pct_above' "
                       "(peak_shift) or 'invalid_for_s' (lost)")
    if len(present) > 1:
        (kind_a, key_a), (kind_b, key_b) = present[:2]
        raise _Invalid(f"key {key_a!r} ({kind_a} rule) mixed with key {key_b!r} ({kind_b} rule); "
                       f"expected the keys of one kind")
    kind = present[0][0]
    allowed = _KIND_KEYS[kind][1]
    foreign = [k for k in item if k not in _COMMON_KEYS and k not in allowed]
    if foreign:
        raise _Invalid(f"key {foreign[0]!r} does not apply to a {kind} rule (expected {', '.join(allowed)})")
    if kind == "threshold":
        return _parse_threshold(item, name, target)
    if kind == "peak_shift":
        return _parse_peak_shift(item, name, target)
    return LostRule(name, target, _check_number("invalid_for_s", _get(item, "invalid_for_s"), minimum=0.0,
                                                strict=True, what="a time > 0 in s"))


def _parse_threshold(item: Mapping, name: str, target: str) -> ThresholdRule:
    if "above" in item and "below" in item:
        raise _Invalid("both 'above' and 'below' given; expected exactly one")
    direction = "above" if "above" in item else "below"
    clear_key, other_key = ("clear_below", "clear_above") if direction == "above" else ("clear_above", "clear_below")
    if other_key in item:
        raise _Invalid(f"key {other_key!r} does not apply to a {direction!r} rule (expected {clear_key!r})")
    column = _check_str("column", _get(item, "column"))
    level = _check_number(direction, item[direction])
    clear = _check_number(clear_key, _get(item, clear_key, level))
    if (direction == "above" and clear > level) or (direction == "below" and clear < level):
        relation = "<=" if direction == "above" else ">="
        raise _Invalid(f"{clear_key} {clear:g} is beyond {direction} {level:g}; expected {clear_key} {relation} "
                       f"{direction}")
    hold_s = _check_number("hold_s", _get(item, "hold_s", 0.0), minimum=0.0, what="a time >= 0 in s")
    clear_hold_s = _check_number("clear_hold_s", _get(item, "clear_hold_s", 0.0), minimum=0.0,
                                 what="a time >= 0 in s")
    return ThresholdRule(name, target, column, direction, level, clear, hold_s, clear_hold_s)


def _parse_peak_shift(item: Mapping, name: str, target: str) -> PeakShiftRule:
    peak_near_hz = _check_number("peak_near_hz", _get(item, "peak_near_hz"), minimum=0.0, strict=True,
                                 what="a frequency > 0 in Hz")
    shift_pct = _check_number("shift_pct_above", _get(item, "shift_pct_above"), minimum=0.0, strict=True,
                              what="a percentage > 0")
    search_pct = _check_number("search_pct", _get(item, "search_pct", 20.0), minimum=0.0, strict=True,
                               what="a percentage > 0")
    if search_pct <= shift_pct:
        raise _Invalid(f"search_pct {search_pct:g} is not above shift_pct_above {shift_pct:g}; expected "
                       f"search_pct > shift_pct_above (peaks outside the search band are ignored)")
    column = _check_str("column", _get(item, "column", "dy_px"))
    missing = _get(item, "missing_is_alarm", False)
    if not isinstance(missing, bool):
        raise _Invalid(f"missing_is_alarm {missing!r}: expected true or false")
    return PeakShiftRule(name, target, peak_near_hz, shift_pct, search_pct, column, missing)


# ----------------------------------------------------------------------------------------------------------------------
# engine


@dataclass(frozen=True)
class AlarmChange:
    """A rule was raised or cleared.

    Attributes
    ----------
    t_s : float
        Sample time of the change, s (the time axis of the tracking).
    t_utc : float
        Wall-clock time of the sample, s since the Unix epoch.
    target, rule, kind : str
        Target, rule name and rule kind (``"threshold"``, ``"peak_shift"``, ``"lost"``).
    state : {"raised", "cleared"}
    value : float
        What triggered the change: the sample value (threshold), the peak
        frequency in Hz (peak shift; NaN when no peak was in the band), the
        seconds without a valid sample (lost).
    threshold : float
        What it was compared with: ``level`` / ``clear_level`` (threshold); the
        limit frequency on the side of the peak, Hz (peak shift; NaN without a
        peak); ``invalid_for_s`` (lost).
    message : str
        One line for people, e.g. ``"tip-high raised: marker dy_mm 5.3 > 5 (held 0.2 s)"``.
    """

    t_s: float
    t_utc: float
    target: str
    rule: str
    kind: str
    state: str
    value: float
    threshold: float
    message: str


class _RuleState:
    __slots__ = ("raised", "pending_t_s", "last_valid_t_s")

    def __init__(self) -> None:
        self.raised = False
        self.pending_t_s: float | None = None     # start of a pending hold (raise or clear)
        self.last_valid_t_s: float | None = None  # lost rules


class AlarmEngine:
    """Evaluates alarm rules sample by sample; keeps one state per rule.

    Parameters
    ----------
    rules : iterable of ThresholdRule, PeakShiftRule or LostRule
        Usually from :func:`parse_alarms`; names must be unique.

    Examples
    --------
    >>> engine = AlarmEngine([ThresholdRule("high", "m", "dy_mm", "above", 5.0, 4.0)])
    >>> [c.message for c in engine.update("m", 0.0, 1.7e9, {"dy_mm": 5.5}, True)]
    ['high raised: m dy_mm 5.5 > 5']
    >>> engine.update("m", 0.1, 1.7e9, {"dy_mm": 4.5}, True), engine.active()
    ([], ('high',))
    >>> [c.state for c in engine.update("m", 0.2, 1.7e9, {"dy_mm": 3.9}, True)]
    ['cleared']
    """

    def __init__(self, rules: Iterable[AlarmRule]) -> None:
        self._rules = tuple(rules)
        self._state: dict[str, _RuleState] = {}
        self._by_target: dict[str, list[AlarmRule]] = {}
        for rule in self._rules:
            if rule.name in self._state:
                raise OptivibError(f"alarms: name {rule.name!r} used twice; expected unique names")
            self._state[rule.name] = _RuleState()
            self._by_target.setdefault(rule.target, []).append(rule)

    @property
    def rules(self) -> tuple[AlarmRule, ...]:
        """The rules, in the order given."""
        return self._rules

    def active(self) -> tuple[str, ...]:
        """Names of the raised rules, in rule order."""
        return tuple(rule.name for rule in self._rules if self._state[rule.name].raised)

    def update(self, target: str, t_s: float, t_utc: float, values: Mapping[str, float],
               valid: bool) -> list[AlarmChange]:
        """Feed one sample of ``target``; evaluates its threshold and lost rules.

        Parameters
        ----------
        target : str
            Target name; samples of targets without rules are ignored.
        t_s : float
            Sample time, s (non-decreasing per target).
        t_utc : float
            Wall-clock time of the sample, s since the epoch (carried into the changes).
        values : mapping of str to float
            Sample values by column, e.g. ``{"dy_px": 0.4, "dy_mm": 1.2}``.  A
            missing or non-finite value is no information for the rules on it.
        valid : bool
            Whether the sample is valid; an invalid sample's values are not used.

        Returns
        -------
        list of AlarmChange
            The changes caused by this sample (usually none).
        """
        changes = []
        for rule in self._by_target.get(target, ()):
            if isinstance(rule, ThresholdRule):
                change = self._threshold(rule, t_s, t_utc, values, valid)
            elif isinstance(rule, LostRule):
                change = self._lost(rule, t_s, t_utc, valid)
            else:
                continue
            if change is not None:
                changes.append(change)
        return changes

    def update_peaks(self, target: str, t_s: float, t_utc: float, f_hz: Sequence[float],
                     column: str) -> list[AlarmChange]:
        """Feed the spectral peak frequencies of ``column`` of ``target``; evaluates its peak-shift rules.

        Parameters
        ----------
        target : str
            Target name.
        t_s, t_utc : float
            Time of the analysis (e.g. the end of its window), s, and its wall-clock time.
        f_hz : sequence of float
            Peak frequencies, Hz, any order; non-finite entries are ignored.
        column : str
            Series the peaks come from; only rules with this ``column`` are evaluated.

        Returns
        -------
        list of AlarmChange
        """
        f = np.asarray(f_hz, dtype=float).ravel()
        f = f[np.isfinite(f)]
        changes = []
        for rule in self._by_target.get(target, ()):
            if isinstance(rule, PeakShiftRule) and rule.column == column:
                change = self._peak_shift(rule, t_s, t_utc, f)
                if change is not None:
                    changes.append(change)
        return changes

    def _change(self, rule: AlarmRule, state: str, t_s: float, t_utc: float, value: float, threshold: float,
                detail: str) -> AlarmChange:
        self._state[rule.name].raised = state == "raised"
        return AlarmChange(float(t_s), float(t_utc), rule.target, rule.name, rule.kind, state, float(value),
                           float(threshold), f"{rule.name} {state}: {rule.target} {detail}")

    def _threshold(self, rule: ThresholdRule, t_s: float, t_utc: float, values: Mapping[str, float],
                   valid: bool) -> AlarmChange | None:
        st = self._state[rule.name]
        value = values.get(rule.column) if valid else None
        value = math.nan if value is None else float(value)
        if not math.isfinite(value):
            st.pending_t_s = None
            return None
        met = rule.recovered(value) if st.raised else rule.exceeds(value)
        if not met:
            st.pending_t_s = None
            return None
        if st.pending_t_s is None:
            st.pending_t_s = t_s
        held_s = t_s - st.pending_t_s
        hold_s = rule.clear_hold_s if st.raised else rule.hold_s
        if held_s + _EPS_S < hold_s:
            return None
        st.pending_t_s = None
        held = f" (held {held_s:.3g} s)" if hold_s > 0 else ""
        if st.raised:
            op = "<" if rule.direction == "above" else ">"
            return self._change(rule, "cleared", t_s, t_utc, value, rule.clear_level,
                                f"{rule.column} {value:.6g} {op} {rule.clear_level:.6g}{held}")
        op = ">" if rule.direction == "above" else "<"
        return self._change(rule, "raised", t_s, t_utc, value, rule.level,
                            f"{rule.column} {value:.6g} {op} {rule.level:.6g}{held}")

    def _lost(self, rule: LostRule, t_s: float, t_utc: float, valid: bool) -> AlarmChange | None:
        st = self._state[rule.name]
        if st.last_valid_t_s is None:
            st.last_valid_t_s = t_s
        gap_s = t_s - st.last_valid_t_s
        if valid:
            st.last_valid_t_s = t_s
            if st.raised:
                return self._change(rule, "cleared", t_s, t_utc, gap_s, rule.invalid_for_s,
                                    f"valid again after {gap_s:.3g} s")
            return None
        if not st.raised and gap_s + _EPS_S >= rule.invalid_for_s:
            return self._change(rule, "raised", t_s, t_utc, gap_s, rule.invalid_for_s,
                                f"no valid sample for {gap_s:.3g} s (limit {rule.invalid_for_s:g} s)")
        return None

    def _peak_shift(self, rule: PeakShiftRule, t_s: float, t_utc: float, f: np.ndarray) -> AlarmChange | None:
        st = self._state[rule.name]
        f0 = rule.peak_near_hz
        in_band = f[np.abs(f - f0) <= f0 * rule.search_pct / 100.0]
        if in_band.size == 0:
            if rule.missing_is_alarm and not st.raised:
                return self._change(rule, "raised", t_s, t_utc, math.nan, math.nan,
                                    f"{rule.column} no peak within {rule.search_pct:g} % of {f0:g} Hz")
            return None
        f_peak = float(in_band[np.argmin(np.abs(in_band - f0))])
        shift_pct = (f_peak - f0) / f0 * 100.0
        limit_hz = f0 * (1.0 + math.copysign(rule.shift_pct_above, shift_pct) / 100.0)
        detail = (f"{rule.column} peak {f_peak:.6g} Hz is {shift_pct:+.3g} % from {f0:g} Hz "
                  f"(limit {rule.shift_pct_above:g} %)")
        if abs(shift_pct) > rule.shift_pct_above and not st.raised:
            return self._change(rule, "raised", t_s, t_utc, f_peak, limit_hz, detail)
        if abs(shift_pct) <= rule.shift_pct_above and st.raised:
            return self._change(rule, "cleared", t_s, t_utc, f_peak, limit_hz, detail)
        return None


# ----------------------------------------------------------------------------------------------------------------------
# sinks


def redact_url(url: str) -> str:
    """``url`` without ``user:password@``, query string and fragment, for logs and messages.

    Strings without a ``scheme://host`` part (a file name, a camera index) come back unchanged.

    >>> redact_url("rtsp://user:pw@host:554/stream?token=abc")
    'rtsp://host:554/stream'
    >>> redact_url("https://hooks.example.org/T0/B1#frag"), redact_url("clip.mp4")
    ('https://hooks.example.org/T0/B1', 'clip.mp4')
    """
    parts = urllib.parse.urlsplit(url)
    if not parts.netloc:  # a path, "C:\\clip.mp4", a camera index
        return url
    return urllib.parse.urlunsplit((parts.scheme, parts.netloc.rpartition("@")[2], parts.path, "", ""))


class Sink(Protocol):
    """Receives alarm changes; :meth:`send` must return at once and never raise."""

    def send(self, change: AlarmChange) -> None:
        """Accept one change for delivery."""

    def close(self, timeout_s: float = 5.0) -> None:
        """Deliver what is pending (waiting at most ``timeout_s``) and release resources."""


def dispatch(changes: Iterable[AlarmChange], sinks: Iterable[Sink]) -> None:
    """Hand every change to every sink; a failing sink is logged, never raised."""
    sinks = list(sinks)
    for change in changes:
        for sink in sinks:
            try:
                sink.send(change)
            except Exception as exc:  # noqa: BLE001 - the tracking loop must go on
                _LOG.error("alarm sink %s failed on %s %s: %s", type(sink).__name__, change.rule, change.state,
                             type(exc).__name__)


class LogSink:
    """Logs each change: WARNING when raised, INFO when cleared.

    Parameters
    ----------
    logger : logging.Logger, optional
        Defaults to this module's logger.
    """

    def __init__(self, logger: logging.Logger | None = None) -> None:
        self._logger = logger or _LOG

    def send(self, change: AlarmChange) -> None:
        """Log ``change.message``."""
        level = logging.WARNING if change.state == "raised" else logging.INFO
        self._logger.log(level, "alarm %s", change.message)

    def close(self, timeout_s: float = 5.0) -> None:
        """Nothing to release."""


_STOP = object()


class _QueueSink:
    """A daemon worker delivering changes from a bounded queue; counts ``sent``, ``failed``, ``dropped``."""

    _label = "sink"

    def __init__(self, max_queue: int, logger: logging.Logger | None, thread_name: str) -> None:
        self._logger = logger or _LOG
        self._queue: queue.Queue = queue.Queue(maxsize=max_queue)
        self._lock = threading.Lock()
        self._counts = {"sent": 0, "failed": 0, "dropped": 0}
        self._closing = threading.Event()  # no new changes accepted
        self._abort = threading.Event()    # close timed out: stop retrying, drop the rest
        self._thread = threading.Thread(target=self._run, name=thread_name, daemon=True)
        self._thread.start()

    @property
    def sent(self) -> int:
        """Changes delivered."""
        return self._counts["sent"]

    @property
    def failed(self) -> int:
        """Changes given up on after a failed delivery (each logged once)."""
        return self._counts["failed"]

    @property
    def dropped(self) -> int:
        """Changes not attempted: the queue was full, the sink closed, or close timed out."""
        return self._counts["dropped"]

    def _count(self, what: str, n: int = 1) -> int:
        with self._lock:
            self._counts[what] += n
            return self._counts[what]

    def send(self, change: AlarmChange) -> None:
        """Queue ``change``; returns at once (drops and counts it when the queue is full)."""
        why = "sink closed" if self._closing.is_set() else ""
        if not why:
            try:
                self._queue.put_nowait(change)
                return
            except queue.Full:
                why = f"queue full ({self._queue.maxsize})"
        if self._count("dropped") == 1:
            self._logger.warning("%s: dropped alarm change %s %s (%s); further drops are only counted",
                                 self._label, change.rule, change.state, why)

    def close(self, timeout_s: float = 5.0) -> None:
        """Deliver what is queued, waiting at most ``timeout_s``, then stop the worker.

        What is still queued after ``timeout_s`` is dropped (and counted); a
        delivery in progress is abandoned after its current attempt.
        """
        if self._closing.is_set():
            return
        self._closing.set()
        deadline = time.monotonic() + max(float(timeout_s), 0.0)
        try:
            self._queue.put(_STOP, timeout=max(float(timeout_s), 0.0))
        except queue.Full:
            pass
        self._thread.join(max(deadline - time.monotonic(), 0.0))
        if not self._thread.is_alive():
            return
        self._abort.set()
        left = 0
        while True:
            try:
                item = self._queue.get_nowait()
            except queue.Empty:
                break
            left += item is not _STOP
        self._queue.put_nowait(_STOP)
        if left:
            self._count("dropped", left)
        self._logger.warning("%s: close timed out after %g s; %d queued alarm changes not delivered",
                             self._label, timeout_s, left)

    def _run(self) -> None:
        while True:
            change = self._queue.get()
            if change is _STOP:
                return
            if self._abort.is_set():
                self._count("dropped")
                continue
            try:
                ok = self._deliver(change)
            except Exception as exc:  # noqa: BLE001 - a worker must survive anything
                self._logger.error("%s: unexpected %s delivering %s %s", self._label, type(exc).__name__,
                                   change.rule, change.state)
                ok = False
            self._count("sent" if ok else "failed")

    def _deliver(self, change: AlarmChange) -> bool:  # pragma: no cover - overridden
        raise NotImplementedError


class _NoRedirect(urllib.request.HTTPRedirectHandler):
    """Redirects are failures: following one would send the token to another address."""

    def redirect_request(self, req, fp, code, msg, headers, newurl):  # noqa: D102
        return None


def _webhook_payload(change: AlarmChange) -> bytes:
    body = {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
            for k, v in dataclasses.asdict(change).items()}
    body["source"] = "optivib"
    return json.dumps(body, allow_nan=False).encode("utf-8")


class WebhookSink(_QueueSink):
    """POSTs each change as JSON to ``url`` from a daemon worker, retrying with back-off.

    The body is the :class:`AlarmChange` fields plus ``"source": "optivib"``
    (NaN as ``null``).  A delivery fails on a connection error, a timeout or
    an HTTP status >= 300 (redirects are not followed); it is retried after
    ``backoff_s[0]``, ``backoff_s[1]``, ... (the last value repeats) until
    ``max_attempts`` attempts, then dropped, counted in ``failed`` and logged
    once.  Logs show :func:`redact_url` of the URL and never the token.

    Parameters
    ----------
    url : str
        ``http://`` or ``https://`` address.  ``user:password@`` in it is sent
        as HTTP basic authentication.
    token_env : str, optional
        Environment variable holding a bearer token, read now; sent as
        ``Authorization: Bearer <token>``.
    timeout_s : float
        Timeout of one attempt, s.
    max_queue : int
        Changes waiting beyond this are dropped (``dropped``).
    backoff_s : sequence of float
        Waits before the 2nd, 3rd, ... attempt, s.
    max_attempts : int
        Attempts per change.
    logger : logging.Logger, optional
        Where failures are logged; defaults to this module's logger.

    Raises
    ------
    OptivibError
        A malformed URL, ``token_env`` not set, or a parameter out of range.
    """

    _label = "webhook"

    def __init__(self, url: str, *, token_env: str | None = None, timeout_s: float = 5.0, max_queue: int = 1000,
                 backoff_s: Sequence[float] = (0.5, 1, 2, 4, 8), max_attempts: int = 6,
                 logger: logging.Logger | None = None) -> None:
        try:
            spec = _webhook_spec({"url": url, "token_env": token_env, "timeout_s": timeout_s, "max_queue": max_queue,
                                  "backoff_s": list(backoff_s), "max_attempts": max_attempts})
        except _Invalid as exc:
            raise OptivibError(f"webhook: {exc}") from None
        headers = {"Content-Type": "application/json", "User-Agent": "optivib"}
        parts = urllib.parse.urlsplit(spec.url)
        self._secrets = [s for s in (parts.password, parts.query, spec.url) if s]
        if spec.token_env is not None:
            token = os.environ.get(spec.token_env, "")
            if not token.strip():
                raise OptivibError(f"webhook: token_env {spec.token_env!r}: environment variable is not set")
            headers["Authorization"] = f"Bearer {token.strip()}"
            self._secrets.append(token.strip())
        elif parts.username is not None:
            user_pw = f"{urllib.parse.unquote(parts.username)}:{urllib.parse.unquote(parts.password or '')}"
            headers["Authorization"] = "Basic " + base64.b64encode(user_pw.encode()).decode("ascii")
        self._post_url = urllib.parse.urlunsplit(parts._replace(netloc=parts.netloc.rpartition("@")[2]))
        self._headers = headers
        self._shown_url = redact_url(spec.url)
        self._timeout_s = spec.timeout_s
        self._backoff_s = spec.backoff_s
        self._max_attempts = spec.max_attempts
        self._opener = urllib.request.build_opener(_NoRedirect)
        super().__init__(spec.max_queue, logger, "optivib-webhook")

    def __repr__(self) -> str:
        return f"WebhookSink({self._shown_url!r})"

    def _scrub(self, text: str) -> str:
        for secret in self._secrets:
            text = text.replace(secret, "***")
        return " ".join(text.split())[:200]

    def _attempt(self, body: bytes) -> str:
        """One POST; '' on success, else why it failed (no secrets)."""
        request = urllib.request.Request(self._post_url, data=body, headers=self._headers, method="POST")
        try:
            with self._opener.open(request, timeout=self._timeout_s) as response:
                response.read()
            return ""
        except urllib.error.HTTPError as exc:
            exc.close()
            return f"HTTP {exc.code}"
        except urllib.error.URLError as exc:
            reason = exc.reason
            if isinstance(reason, OSError):
                return self._scrub(reason.strerror or str(reason) or type(reason).__name__)
            return self._scrub(str(reason))
        except (OSError, http.client.HTTPException, ValueError) as exc:
            return self._scrub(f"{type(exc).__name__}: {exc}")

    def _deliver(self, change: AlarmChange) -> bool:
        body = _webhook_payload(change)
        reason = ""
        attempts = 0
        for attempt in range(self._max_attempts):
            if attempt and self._abort.wait(self._backoff_s[min(attempt - 1, len(self._backoff_s) - 1)]):
                reason += "; close timed out"
                break
            attempts += 1
            reason = self._attempt(body)
            if not reason:
                return True
        self._logger.warning("webhook %s: gave up on alarm change %s %s at t_utc %.3f after %d attempts (%s)",
                             self._shown_url, change.rule, change.state, change.t_utc, attempts, reason)
        return False


def _command_env(change: AlarmChange) -> dict[str, str]:
    return {
        "OPTIVIB_ALARM_RULE": change.rule,
        "OPTIVIB_ALARM_KIND": change.kind,
        "OPTIVIB_ALARM_STATE": change.state,
        "OPTIVIB_ALARM_TARGET": change.target,
        "OPTIVIB_ALARM_VALUE": f"{change.value:.9g}",
        "OPTIVIB_ALARM_THRESHOLD": f"{change.threshold:.9g}",
        "OPTIVIB_ALARM_T_S": f"{change.t_s:.6f}",
        "OPTIVIB_ALARM_T_UTC": f"{change.t_utc:.6f}",
        "OPTIVIB_ALARM_MESSAGE": change.message,
    }


class CommandSink(_QueueSink):
    """Runs ``argv`` once per change from a daemon worker, the change in environment variables.

    The command sees ``OPTIVIB_ALARM_RULE``, ``_KIND``, ``_STATE``
    (``raised``/``cleared``), ``_TARGET``, ``_VALUE``, ``_THRESHOLD``, ``_T_S``,
    ``_T_UTC`` (s since the epoch) and ``_MESSAGE``, besides the caller's
    environment; no shell is involved.  A command that cannot start, exits
    non-zero or runs longer than ``timeout_s`` (it is killed) is logged and
    counted in ``failed``; changes beyond ``max_queue`` are dropped.

    Parameters
    ----------
    argv : list of str
        Program and arguments.
    timeout_s : float
        Longest run of one command, s.
    max_queue : int
        Changes waiting beyond this are dropped (``dropped``).
    logger : logging.Logger, optional
        Where failures are logged; defaults to this module's logger.
    """

    _label = "command"

    def __init__(self, argv: Sequence[str], *, timeout_s: float = 30.0, max_queue: int = 100,
                 logger: logging.Logger | None = None) -> None:
        try:
            spec = _command_spec({"argv": argv, "timeout_s": timeout_s, "max_queue": max_queue})
        except _Invalid as exc:
            raise OptivibError(f"command: {exc}") from None
        self._argv = list(spec.argv)
        self._timeout_s = spec.timeout_s
        super().__init__(spec.max_queue, logger, "optivib-command")

    def _deliver(self, change: AlarmChange) -> bool:
        env = {**os.environ, **_command_env(change)}
        program = self._argv[0]
        try:
            proc = subprocess.run(self._argv, env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, timeout=self._timeout_s, check=False)
        except subprocess.TimeoutExpired:
            why = f"killed after {self._timeout_s:g} s"
        except OSError as exc:
            why = f"cannot run: {exc.strerror or type(exc).__name__}"
        else:
            if proc.returncode == 0:
                return True
            last = proc.stderr.decode("utf-8", "replace").strip().splitlines()[-1:] if proc.stderr else []
            why = f"exit status {proc.returncode}" + (f": {last[0][:200]}" if last else "")
        self._logger.warning("alarm command %s for %s %s: %s", program, change.rule, change.state, why)
        return False


# ----------------------------------------------------------------------------------------------------------------------
# sink configuration


@dataclass(frozen=True)
class LogSinkSpec:
    """``{log: true}``: log the changes."""


@dataclass(frozen=True)
class WebhookSinkSpec:
    """``{webhook: {url: ..., token_env: ..., ...}}`` (or ``{webhook: URL}``): see :class:`WebhookSink`."""

    url: str
    token_env: str | None = None
    timeout_s: float = 5.0
    max_queue: int = 1000
    backoff_s: tuple[float, ...] = (0.5, 1.0, 2.0, 4.0, 8.0)
    max_attempts: int = 6

    def __repr__(self) -> str:
        return (f"WebhookSinkSpec(url={redact_url(self.url)!r}, token_env={self.token_env!r}, "
                f"timeout_s={self.timeout_s!r}, max_queue={self.max_queue!r}, backoff_s={self.backoff_s!r}, "
                f"max_attempts={self.max_attempts!r})")


@dataclass(frozen=True)
class CommandSinkSpec:
    """``{command: [program, arg, ...]}`` (or ``{command: {argv: [...], timeout_s: 30}}``): see :class:`CommandSink`."""

    argv: tuple[str, ...]
    timeout_s: float = 30.0
    max_queue: int = 100


SinkSpec = LogSinkSpec | WebhookSinkSpec | CommandSinkSpec

_SINK_KINDS = ("log", "webhook", "command")
_WEBHOOK_KEYS = ("url", "token_env", "timeout_s", "max_queue", "backoff_s", "max_attempts")
_COMMAND_KEYS = ("argv", "timeout_s", "max_queue")


def _check_keys(item: Mapping, allowed: Sequence[str]) -> None:
    unknown = [k for k in item if k not in allowed]
    if unknown:
        raise _Invalid(f"unknown key {unknown[0]!r} (expected {', '.join(allowed)})")


def _webhook_spec(item: Mapping) -> WebhookSinkSpec:
    _check_keys(item, _WEBHOOK_KEYS)
    url = _check_str("url", _get(item, "url"))
    try:
        parts = urllib.parse.urlsplit(url)
        parts.port  # noqa: B018 - raises ValueError on a bad port
    except ValueError:
        raise _Invalid(f"url {redact_url(url)!r}: expected http://host[:port]/path or https://...") from None
    if parts.scheme not in ("http", "https") or not parts.hostname:
        raise _Invalid(f"url {redact_url(url)!r}: expected http://host[:port]/path or https://...")
    token_env = _get(item, "token_env", None)
    if token_env is not None:
        token_env = _check_str("token_env", token_env)
        if parts.username is not None:
            raise _Invalid("token_env given and user:password in url; expected one way to authenticate")
    backoff = _get(item, "backoff_s", [0.5, 1.0, 2.0, 4.0, 8.0])
    if not isinstance(backoff, (list, tuple)) or not backoff:
        raise _Invalid(f"backoff_s {backoff!r}: expected a non-empty list of waits in s")
    return WebhookSinkSpec(
        url=url,
        token_env=token_env,
        timeout_s=_check_number("timeout_s", _get(item, "timeout_s", 5.0), minimum=0.0, strict=True,
                                what="a time > 0 in s"),
        max_queue=_check_int("max_queue", _get(item, "max_queue", 1000), 1),
        backoff_s=tuple(_check_number("backoff_s", b, minimum=0.0, what="waits >= 0 in s") for b in backoff),
        max_attempts=_check_int("max_attempts", _get(item, "max_attempts", 6), 1),
    )


def _command_spec(item: Mapping) -> CommandSinkSpec:
    _check_keys(item, _COMMAND_KEYS)
    argv = _get(item, "argv")
    if (not isinstance(argv, (list, tuple)) or not argv or not all(isinstance(a, str) for a in argv)
            or not argv[0].strip()):
        raise _Invalid(f"argv {argv!r}: expected a non-empty list of strings (program, arguments)")
    return CommandSinkSpec(
        argv=tuple(argv),
        timeout_s=_check_number("timeout_s", _get(item, "timeout_s", 30.0), minimum=0.0, strict=True,
                                what="a time > 0 in s"),
        max_queue=_check_int("max_queue", _get(item, "max_queue", 100), 1),
    )


def parse_sinks(items, where: str) -> list[SinkSpec]:
    """Sink specifications from the ``sinks:`` list of a config; starts nothing.

    Parameters
    ----------
    items : list of mapping or None
        Each a mapping with one key: ``log: true``, ``webhook: URL`` or
        ``webhook: {url, token_env, timeout_s, max_queue, backoff_s,
        max_attempts}``, ``command: [program, arg, ...]`` or ``command:
        {argv, timeout_s, max_queue}``.  ``log: false`` is skipped; None: no sinks.
    where : str
        Where the list comes from, for the error messages.

    Returns
    -------
    list of LogSinkSpec, WebhookSinkSpec, CommandSinkSpec
        For :func:`make_sinks`.  Environment variables (``token_env``) are read only there.

    Raises
    ------
    OptivibError
        ``"<where>: sinks[<i>]...: <what is wrong, naming the key>"``.

    Examples
    --------
    >>> parse_sinks([{"log": True}, {"command": ["notify-send", "alarm"]}], "run.yaml")
    [LogSinkSpec(), CommandSinkSpec(argv=('notify-send', 'alarm'), timeout_s=30.0, max_queue=100)]
    >>> parse_sinks([{"email": "ops@example.org"}], "run.yaml")
    Traceback (most recent call last):
    optivib._errors.OptivibError: run.yaml: sinks[0]: unknown key 'email' (expected log, webhook or command)
    """
    if items is None:
        return []
    if not isinstance(items, (list, tuple)):
        raise OptivibError(f"{where}: sinks: expected a list of sinks, got {type(items).__name__}")
    specs: list[SinkSpec] = []
    for i, item in enumerate(items):
        if not isinstance(item, Mapping) or len(item) != 1:
            raise OptivibError(f"{where}: sinks[{i}]: expected a mapping with one key: log, webhook or command")
        ((kind, value),) = item.items()
        if kind not in _SINK_KINDS:
            raise OptivibError(f"{where}: sinks[{i}]: unknown key {kind!r} (expected log, webhook or command)")
        try:
            if kind == "log":
                if not isinstance(value, bool):
                    raise _Invalid(f"log {value!r}: expected true or false")
                if value:
                    specs.append(LogSinkSpec())
            elif kind == "webhook":
                specs.append(_webhook_spec({"url": value} if isinstance(value, str) else _mapping(value, kind)))
            else:
                specs.append(_command_spec({"argv": value} if isinstance(value, (list, tuple))
                                           else _mapping(value, kind)))
        except _Invalid as exc:
            raise OptivibError(f"{where}: sinks[{i}] ({kind}): {exc}") from None
    return specs


def _mapping(value, kind: str) -> Mapping:
    if not isinstance(value, Mapping):
        shown = "a URL or a mapping" if kind == "webhook" else "a list of strings or a mapping"
        raise _Invalid(f"{kind} {type(value).__name__}: expected {shown}")
    return value


def make_sinks(specs: Iterable[SinkSpec], logger: logging.Logger | None = None) -> list[Sink]:
    """Build (and start) the sinks of :func:`parse_sinks`.

    Raises
    ------
    OptivibError
        A webhook's ``token_env`` is not set; the sinks built so far are closed first.
    """
    sinks: list[Sink] = []
    try:
        for spec in specs:
            if isinstance(spec, LogSinkSpec):
                sinks.append(LogSink(logger))
            elif isinstance(spec, WebhookSinkSpec):
                sinks.append(WebhookSink(spec.url, token_env=spec.token_env, timeout_s=spec.timeout_s,
                                         max_queue=spec.max_queue, backoff_s=spec.backoff_s,
                                         max_attempts=spec.max_attempts, logger=logger))
            elif isinstance(spec, CommandSinkSpec):
                sinks.append(CommandSink(list(spec.argv), timeout_s=spec.timeout_s, max_queue=spec.max_queue,
                                         logger=logger))
            else:
                raise OptivibError(f"sinks: {type(spec).__name__}: expected a sink spec from parse_sinks")
    except BaseException:
        for sink in sinks:
            sink.close(timeout_s=1.0)
        raise
    return sinks
