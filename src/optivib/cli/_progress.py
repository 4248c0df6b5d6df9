"""A small progress bar on stderr, driven by the library's ``progress`` callbacks."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """Callable ``progress(done, total)`` that draws ``[####    ] 120/500 frames 85.3 frames/s``.

    Drawn only when enabled and stderr is a terminal (or ``force=True``);
    redraws at most 10 times per second.  ``total`` may be ``None`` when the
    length of the input is unknown.
    """

    def __init__(self, label: str = "frames", enabled: bool = True, force: bool = False, width: int = 30,
                 rate: bool = True):
        self.label = label
        self.rate = rate
        self.enabled = enabled and (force or sys.stderr.isatty())
        self.width = width
        self._t0 = time.perf_counter()
        self._last = 0.0
        self._drawn = False

    def __call__(self, done: int, total: int | None = None, note: str = "") -> None:
        """Draw ``done`` of ``total``; ``note`` is appended (e.g. a second rate)."""
        if not self.enabled:
            return
        now = time.perf_counter()
        if now - self._last < 0.1 and (total is None or done < total):
            return
        self._last = now
        rate = f" {done / max(now - self._t0, 1e-9):.1f} {self.label}/s" if self.rate else ""
        if total:
            filled = int(self.width * min(done / total, 1.0))
            bar = "#" * filled + " " * (self.width - filled)
            text = f"\r[{bar}] {done}/{total} {self.label}{rate}"
        else:
            text = f"\r{done} {self.label}{rate}"
        if note:
            text += f", {note}"
        sys.stderr.write(text)
        sys.stderr.flush()
        self._drawn = True

    def close(self) -> None:
        if self._drawn:
            sys.stderr.write("\n")
            sys.stderr.flush()
            self._drawn = False


def progress_for(ctx_obj: dict | None, label: str = "frames", rate: bool = True) -> ProgressBar:
    """The bar a command should use, honouring ``-q``."""
    quiet = (ctx_obj or {}).get("quiet", 0)
    return ProgressBar(label=label, enabled=quiet == 0, rate=rate)
