"""Live monitoring: frames as they arrive -> the trackers of ``optivib track`` -> a SQLite store, rolling
spectrum peaks, alarms (``optivib monitor``).

:func:`run_monitor` is the loop (:mod:`optivib.monitor._run`), :class:`Store` the database
(:mod:`optivib.monitor._store`, schema in its docstring and ``docs/how-to/monitoring.md``), :class:`LiveSource` the
sources, :func:`parse_alarms`/:func:`parse_sinks` the rules and where their changes go, and
:func:`load_monitor_config` reads ``monitor.yaml``: the sections of :mod:`optivib.config` plus
``monitor`` (:class:`MonitorOptions`), ``alarms``, ``sinks`` and ``fusion`` (pose sources fused online,
:mod:`optivib.monitor._poses`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from .._errors import OptivibError
from ..config import MeasureConfig, read_config_file, section_keys
from ._alarms import AlarmChange, AlarmEngine, make_sinks, parse_alarms, parse_sinks
from ._rolling import RollingPeaks
from ._run import MonitorOptions, MonitorResult, run_monitor
from ._sources import LiveSource
from ._store import SCHEMA_VERSION, Store

__all__ = ["run_monitor", "MonitorOptions", "MonitorResult", "Store", "SCHEMA_VERSION", "LiveSource",
           "AlarmEngine", "AlarmChange", "parse_alarms", "parse_sinks", "make_sinks", "RollingPeaks",
           "MonitorConfig", "load_monitor_config"]

_MONITOR_SECTIONS = ("monitor", "alarms", "sinks", "fusion")


@dataclass(frozen=True)
class MonitorConfig:
    """Everything ``monitor.yaml`` holds: the measurement, the loop's options, alarm rules, sinks and the
    online pose fusion (:mod:`optivib.monitor._poses`; None without a ``fusion`` section)."""

    measure: MeasureConfig
    options: MonitorOptions
    alarms: tuple
    sinks: list
    fusion: object = None


def load_monitor_config(path=None, doc: dict | None = None) -> MonitorConfig:
    """Read ``monitor.yaml`` (or take its parsed ``doc``): every key checked before anything starts.

    Raises
    ------
    OptivibError
        Unreadable file, unknown section or key, impossible rule (one line naming the file and key).
    """
    where = str(path) if path is not None else "config"
    if doc is None and path is not None:
        doc = read_config_file(path)
    doc = {} if doc is None else doc
    if not isinstance(doc, dict):
        raise OptivibError(f"{where}: expected a mapping of sections")
    measure = MeasureConfig.from_dict({k: v for k, v in doc.items() if k not in _MONITOR_SECTIONS}, where)
    mon = section_keys(doc.get("monitor"), "monitor", MonitorOptions, where)
    for k, v in mon.items():
        f = next(f for f in dataclasses.fields(MonitorOptions) if f.name == k)
        kind = bool if f.type in ("bool",) else (int if f.type == "int" else float)
        if v is not None and (isinstance(v, bool) != (kind is bool) or not isinstance(v, (int, float))):
            raise OptivibError(f"{where}: monitor.{k}: expected {'true or false' if kind is bool else 'a number'}, "
                               f"got {v!r}")
    try:
        options = MonitorOptions(**mon)
    except OptivibError as exc:
        raise OptivibError(f"{where}: {exc}") from None
    from ._poses import parse_fusion

    return MonitorConfig(measure, options, parse_alarms(doc.get("alarms"), where), parse_sinks(doc.get("sinks"), where),
                         parse_fusion(doc.get("fusion"), where))
