"""The documentation site builds strictly (every page, link, API and CLI page; a warning fails it), and the
README points only at pages that exist."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_the_site_builds_strictly(tmp_path):
    pytest.importorskip("mkdocs")
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(tmp_path / "site")],
                          cwd=ROOT, capture_output=True, text=True, timeout=240,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert proc.returncode == 0, proc.stderr[-3000:]
    site = tmp_path / "site"
    cli = (site / "reference" / "cli" / "index.html").read_text(encoding="utf-8")
    # the CLI page is generated from the commands themselves: every one of them is on it
    from optivib.cli.main import COMMANDS

    assert all(f'id="optivib-{name}"' in cli for name in COMMANDS)
    api = (site / "reference" / "api" / "measure" / "index.html").read_text(encoding="utf-8")
    assert "measure_video" in api and "MeasureConfig" in api  # from the numpydoc docstrings
    assert "fonts.googleapis" not in (site / "index.html").read_text(encoding="utf-8")  # works offline


def test_the_readme_is_short_and_its_links_exist():
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    assert len(text.encode()) <= 10_000
    for target in re.findall(r"\]\(((?!https?://)[^)#]+)", text):
        assert (ROOT / target).exists(), target
