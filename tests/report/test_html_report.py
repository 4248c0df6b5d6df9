"""``optivib report``: one self-contained HTML page of a run folder, checked in a real headless browser."""

from __future__ import annotations

import base64
import re

import cv2
import numpy as np
import pytest

from browser import console_messages, needs_chromium, run_chromium
from optivib.cli.main import main
from optivib.synth import CheckerboardTarget, Scene, sinusoid, write_video

F_HZ = 4.1  # the marker's vertical tone
FPS = 50.0


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("report")
    sc = Scene((120, 140), (CheckerboardTarget((70.4, 60.3), square_px=14.0,
                                               trajectory=sinusoid((0.4, 1.5), (2.7, F_HZ))),),
               n_frames=200, fps_hz=FPS, noise_sigma=2.0, blur_sigma_px=0.8, seed=4)
    video = write_video(sc, d / "clip.mkv", codec="ffv1", pix_fmt="gray")
    run = d / "run"
    assert main(["-qq", "track", str(video), "--board", "3x3", "--scale", "0.5", "-o", str(run)]) == 0
    assert main(["-qq", "spectrum", str(run / "targets.csv"), "-o", str(run / "spectrum")]) == 0
    assert main(["-qq", "report", str(run)]) == 0
    return run


def test_the_report_is_one_self_contained_page(run_dir):
    page = (run_dir / "report.html").read_text(encoding="utf-8")
    # nothing is fetched: no script, no style sheet, no remote image; every figure is an embedded PNG
    assert "<script" not in page and "<link" not in page
    assert not re.search(r"""(src|href)=["'](?!data:)""", page)
    images = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    assert len(images) == 2 + 2 + 1  # dx, dy, their spectra, and spectrum/spectrum.png of optivib spectrum
    for b64 in images:
        assert base64.b64decode(b64)[:8] == b"\x89PNG\r\n\x1a\n"
    # the content: completeness, validity, the settings, the peak found by optivib spectrum and by the report
    assert "complete" in page and "200 of 200 (100.0 %)" in page and "scale.mm_per_px" in page
    assert "spectrum/peaks.csv" in page and "spectrum/spectrum.png" in page
    peaks = re.findall(r"<tr><td>dy</td><td class=\"num\">1</td><td class=\"num\">([0-9.]+)</td>", page)
    # the strongest dy peak at the tone, printed to a tenth of the 1/4 Hz bin
    assert peaks and abs(float(peaks[0]) - F_HZ) < 0.1 * FPS / 200 and len(peaks[0].split(".")[1]) == 2


@needs_chromium
def test_the_report_loads_in_a_browser_without_errors_and_shows_its_figures(run_dir, tmp_path):
    url = (run_dir / "report.html").as_uri()
    png = tmp_path / "report.png"
    proc = run_chromium(url, tmp_path, "--window-size=1200,2000", "--hide-scrollbars", f"--screenshot={png}",
                        "--dump-dom", budget_ms=2000)
    assert console_messages(proc.stderr, "file://") == []
    dom = proc.stdout
    assert dom.count("<img") == 5 and "<h2>Targets</h2>" in dom
    img = cv2.imread(str(png))
    assert img is not None and img.shape == (2000, 1200, 3)
    # the figures are drawn: the displacement trace in matplotlib's first colour (BGR), over many pixels
    assert np.all(np.abs(img.astype(int) - (180, 119, 31)) < 40, axis=2).sum() > 2000


@pytest.mark.parametrize("case, needle", [("missing", "no such run folder"), ("empty", "no run.json")])
def test_bad_run_folders_are_one_line_errors(case, needle, tmp_path, capsys):
    d = tmp_path / "x"
    if case == "empty":
        d.mkdir()
    code = main(["report", str(d)])
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1 and needle in err
    assert not (d / "report.html").exists()


def test_output_file_folder_created_like_every_command_does(run_dir, tmp_path, capsys):
    out = tmp_path / "sent" / "boom.html"  # a folder that does not exist yet (issue 16: every command creates it)
    assert main(["-q", "report", str(run_dir), "-o", str(out)]) == 0, capsys.readouterr().err
    images = re.compile(r'src="data:image/png;base64,[^"]+"')  # the page's time stamp aside, the same page
    assert images.findall(out.read_text(encoding="utf-8")) == \
        images.findall((run_dir / "report.html").read_text(encoding="utf-8"))
    (tmp_path / "a_file").write_text("")
    code = main(["report", str(run_dir), "-o", str(tmp_path / "a_file" / "r.html")])
    err = capsys.readouterr().err.strip()
    assert code == 1 and len(err.splitlines()) == 1 and "cannot create output folder" in err
