"""Markerless tracking on real clips from ../shared/data (MIT guitar and crane, Tacoma Narrows).

The MIT videos' licence is unclear, so they are not copied into tests/data: these tests read them from
``../shared/data`` (beside the checkout, as in CI) and skip with a reason when it is absent.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from optivib._errors import OptivibError
from optivib.cli.main import main
from optivib.signal import amplitude_spectrum, find_peaks, load_series

SHARED = Path(__file__).resolve().parents[2].parent / "shared" / "data"
GUITAR = SHARED / "mit-vidmag-videos" / "guitar.mp4"
CRANE = SHARED / "mit-vidmag-videos" / "crane_crop.mp4"
TACOMA = SHARED / "pyidi-tacoma-bridge" / "tacoma_bridge.mp4"


def _groups(targets_csv):
    with open(targets_csv, newline="") as f:
        return sorted({r["target"] for r in csv.DictReader(f)} - {"static", "mixed"})


@pytest.mark.skipif(not GUITAR.is_file(), reason=f"{GUITAR} absent (../shared/data is not beside the checkout)")
def test_guitar_strings_from_automatic_features(tmp_path, capsys):
    # captured at 600 fps, stored at 29.97: --fps 600 is the true time base
    out = tmp_path / "guitar"
    assert main(["-q", "track", str(GUITAR), "--target", "features", "--fps", "600", "--max-points", "60",
                 "-o", str(out)]) == 0, capsys.readouterr().err
    # the strings move by a fraction of a pixel, and the residual gate fires on the noise (8346 updates);
    # the reference templates' estimates agree with the updated ones' and are as precise, so after the
    # record 7585 of those runs are drift-free again: median drift-free fraction 0.953 (before: 0.095 and
    # a warning, issue 16; the clip decodes the same every time, so the margin is not a draw of noise)
    tracker = json.loads((out / "run.json").read_text())["tracker"]
    assert sum(tracker["reference_updates"]) > 1000
    assert np.median([f for f in tracker["drift_free_fraction"] if f is not None]) > 0.95
    tops = []
    for g in _groups(out / "targets.csv"):
        s = load_series(out / "targets.csv", column="dy_px", target=g)
        peaks = find_peaks(amplitude_spectrum(s.values, s.fs_hz), n_peaks=1, f_min_hz=20.0, f_max_hz=200.0,
                           min_prominence=3.0)
        if len(peaks):
            tops.append(float(peaks.f_hz[0]))
    # the vibrating strings come out as their own groups; the record is 0.5 s (bin width 2 Hz, peaks
    # interpolated between bins).  Acceptance: within 2 % of the nominal low E (82.41 Hz) and A (110 Hz)
    # (measured 80.92 and 108.46 Hz: the strings sit ~1.5 % flat)
    assert any(abs(f - 82.41) / 82.41 < 0.02 for f in tops), tops
    assert any(abs(f - 110.0) / 110.0 < 0.02 for f in tops), tops


@pytest.mark.skipif(not CRANE.is_file(), reason=f"{CRANE} absent (../shared/data is not beside the checkout)")
def test_crane_sway_below_the_resolution_limit(tmp_path, capsys):
    out = tmp_path / "crane"
    assert main(["-q", "track", str(CRANE), "--target", "features", "-o", str(out)]) == 0, capsys.readouterr().err
    groups = _groups(out / "targets.csv")
    assert groups  # the crane sways: at least one moving group
    s = load_series(out / "targets.csv", column="dx_px", target=groups[0])
    spec = amplitude_spectrum(s.values, s.fs_hz)
    f = spec.f_hz[1:][np.argmax(spec.amplitude_fft[1:])]
    # 8.8 s hold about two sway periods: the resolution is 1 / 8.8 s = 0.11 Hz, so only "a sway below
    # ~0.35 Hz" is a meaningful check (the authors' band is 0.2-0.25 Hz)
    assert 0.05 < f < 0.35, f


@pytest.mark.skipif(not TACOMA.is_file(), reason=f"{TACOMA} absent (../shared/data is not beside the checkout)")
def test_tacoma_sway_through_large_motion(tmp_path, capsys):
    out = tmp_path / "tacoma"
    code = main(["track", str(TACOMA), "--target", "features", "-o", str(out)])
    err = capsys.readouterr().err
    assert code == 0, err
    # the transfer repeats pictures (4 of every 6 frames): said, and recorded
    assert "162 of 248 frames repeat the previous picture" in err
    assert json.loads((out / "run.json").read_text())["tracker"]["repeated_frames"] == 162
    best = None
    for g in _groups(out / "targets.csv"):
        try:
            s = [load_series(out / "targets.csv", column=c, target=g) for c in ("dx_px", "dy_px")]
        except OptivibError:  # more than 20 % invalid: not a usable series
            continue
        ptp = max(np.ptp(v.values) for v in s)
        if best is None or ptp > best[0]:
            best = (ptp, max(s, key=lambda v: np.ptp(v.values)))
    assert best is not None
    ptp, s = best
    # tens of px of sway tracked through the repeated pictures and the deck's roll (the old tracker lost
    # every moving point within a few frames)
    assert ptp > 20.0, ptp
    spec = amplitude_spectrum(s.values, s.fs_hz)
    f = spec.f_hz[1:][np.argmax(spec.amplitude_fft[1:])]
    # 8.3 s at the clip's 30 fps hold about two periods: resolution 1 / 8.3 s = 0.12 Hz.  SOURCE.md's
    # qualitative band for the dominant motion is 0.1-0.35 Hz (the film's true speed is unknown)
    assert 0.1 < f < 0.35, f
