"""Headless Debian ``chromium`` for the tests that check a page in a real browser (the monitoring dashboard,
the HTML report); skipped with a reason when it is not installed (``.ci/run`` installs it)."""

from __future__ import annotations

import shutil
import subprocess

import pytest

CHROMIUM = shutil.which("chromium")
needs_chromium = pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed (apt-get install chromium): "
                                                             "the browser tests need it")


def run_chromium(url, tmp_path, *args, budget_ms: int = 8000):
    """Headless chromium on ``url`` for ``budget_ms`` of virtual time (the page's timers run); no network
    but what the page itself asks for (and no proxy, sync or update traffic)."""
    cmd = [CHROMIUM, "--headless=new", "--no-sandbox", "--disable-gpu", f"--user-data-dir={tmp_path / 'profile'}",
           "--no-first-run", "--no-default-browser-check", "--disable-extensions", "--disable-sync",
           "--disable-background-networking", "--disable-component-update", "--no-proxy-server",
           "--enable-logging=stderr", "--v=0", f"--virtual-time-budget={budget_ms}", *args, url]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=90)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return proc


def console_messages(stderr: str, origin: str) -> list[str]:
    """The page's console messages and uncaught errors in chromium's log (``origin``: the page's URL prefix)."""
    return [ln for ln in stderr.splitlines() if ("CONSOLE" in ln and origin in ln) or "Uncaught" in ln]
