"""``optivib spectrum --per-point`` end to end, through ``optivib.cli.main.main``."""

import csv
import json

import numpy as np
import pytest

from optivib.cli.main import main

FS_HZ = 60.0
N = 640
F1, F2 = 3.1, 7.7
AMP = np.array([1.0, 0.8, 0.6, 0.5, 0.7, 0.9])
PHASE_DEG = np.array([20.0, 25.0, 15.0, 200.0, 205.0, 195.0])
AMP2 = np.array([0.3, 0.0, 0.3, 0.0, 0.3, 0.0])
NOISE_PX = 0.02
OUTPUTS = {"per_point_peaks.csv", "common_peaks.csv", "ods.csv", "ods.png", "spectrum.json"}


@pytest.fixture
def points_csv(tmp_path):
    """Six points of target 'beam' (two antiphase groups at 3.1 Hz, 7.7 Hz on three), 5-frame gap in point 1."""
    rng = np.random.default_rng(11)
    t = np.arange(N) / FS_HZ
    dy = (AMP * np.cos(2 * np.pi * F1 * t[:, None] + np.radians(PHASE_DEG))
          + AMP2 * np.cos(2 * np.pi * F2 * t[:, None] + 1.0) + rng.normal(0.0, NOISE_PX, (N, 6)))
    lines = ["frame,t_s,target,point,x_px,y_px,dx_px,dy_px,sigma_px,valid,reason"]
    for k in range(N):
        for i in range(6):
            if i == 1 and 300 <= k < 305:
                lines.append(f"{k},{t[k]:.9g},beam,{i},nan,nan,nan,nan,nan,0,lost")
            else:
                lines.append(f"{k},{t[k]:.9g},beam,{i},{100 + 60 * i:.6f},{200 + 10 * i + dy[k, i]:.6f},"
                             f"0.000000,{dy[k, i]:.6f},0.01,1,ok")
    p = tmp_path / "points.csv"
    p.write_text("\n".join(lines) + "\n")
    return p


def _read(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], rows[1:]


def _one_line_error(err: str) -> str:
    # logged warnings (e.g. the filled gap of point 1) may precede the error line
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("WARNING ")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("optivib spectrum: error: ")
    return lines[0]


def _wrap(d):
    return (np.asarray(d, dtype=float) + 180.0) % 360.0 - 180.0


def test_end_to_end_with_video_background(points_csv, tmp_path, capsys):
    video = tmp_path / "clip.npy"
    frames = np.zeros((2, 300, 500), dtype=np.uint8)
    frames[:, :, 250:] = 200  # a recognisable background: right half bright
    np.save(video, frames)
    out = tmp_path / "out"
    rc = main(["spectrum", str(points_csv), "--per-point", "--video", str(video), "--fps", "60", "-o", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert {p.name for p in out.iterdir()} == OUTPUTS  # and no temporary files left behind

    df = FS_HZ / N
    header, rows = _read(out / "common_peaks.csv")
    assert header == ["rank", "f_hz", "relative_amplitude", "n_points"]
    assert [float(r[1]) for r in rows] == pytest.approx([F1, F2], abs=0.1 * df)
    assert [int(r[3]) for r in rows] == [6, 3]

    header, rows = _read(out / "per_point_peaks.csv")
    assert header == ["target", "point", "x_px", "y_px", "rank", "f_hz", "amplitude_px"]
    firsts = [r for r in rows if r[4] == "1"]
    assert [r[1] for r in firsts] == [str(i) for i in range(6)]
    assert [float(r[5]) for r in firsts] == pytest.approx([F1] * 6, abs=0.1 * df)
    assert [float(r[6]) for r in firsts] == pytest.approx(AMP.tolist(), rel=0.02)
    assert [float(r[2]) for r in firsts] == pytest.approx([100 + 60 * i for i in range(6)])

    header, rows = _read(out / "ods.csv")
    assert header == ["target", "point", "x_px", "y_px", "amplitude_px", "phase_deg", "sigma_amplitude_px",
                      "sigma_phase_deg"]
    v = np.array([r[2:] for r in rows], dtype=float)
    amp, phase, s_amp, s_phase = v[:, 2], v[:, 3], v[:, 4], v[:, 5]
    assert np.all(np.abs(amp - AMP) < 5 * s_amp + 2e-3), amp
    err = _wrap(phase - _wrap(PHASE_DEG - PHASE_DEG[0]))
    assert np.all(np.abs(err) < 5 * s_phase + 0.2), (err, s_phase)

    from matplotlib.image import imread

    img = imread(out / "ods.png")
    assert img.shape[0] > 300 and img.shape[1] > 400
    assert img[..., :3].std() > 0.1  # the background and arrows are drawn

    run = json.loads((out / "spectrum.json").read_text())
    assert run["command"] == "spectrum --per-point" and run["n_points"] == 6
    assert run["ods_f_hz"] == pytest.approx(F1, abs=0.1 * df) and run["reference"]["point"] == "0"
    assert run["common_peak_method"] == "mean" and run["fps_override_hz"] == 60.0
    assert "deflection shape at 3.09" in captured.out and "(reference point 0)" in captured.out


def test_at_frequency_blank_canvas(points_csv, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["spectrum", str(points_csv), "--per-point", "--at-frequency", "7.7", "--target", "beam",
               "-o", str(out)])
    assert rc == 0, capsys.readouterr().err
    _, rows = _read(out / "ods.csv")
    amp = np.array([float(r[4]) for r in rows])
    np.testing.assert_allclose(amp[[0, 2, 4]], 0.3, atol=0.01)
    assert np.all(amp[[1, 3, 5]] < 0.01)
    assert (out / "ods.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("args, match", [
    (["--column", "dz_px"], "no column 'dz_px'; available: frame, t_s, target, point"),
    (["--target", "dead"], "target 'dead' point '0': only 0 valid samples in 'dy_px'"),
    (["--target", "beam", "--at-frequency", "31"], "--at-frequency 31: expected a frequency between 0 and 30 Hz (fs/2)"),
    (["--target", "beam", "--damping"], "--damping: not available with --per-point"),
])
def test_bad_input_one_line_exit_1(points_csv, tmp_path, capsys, args, match):
    text = points_csv.read_text().splitlines()
    points_csv.write_text("\n".join(text + [f"{k},{k / FS_HZ:.9g},dead,0,nan,nan,nan,nan,nan,0,lost"
                                            for k in range(N)]) + "\n")
    out = tmp_path / "out"
    rc = main(["spectrum", str(points_csv), "--per-point", *args, "-o", str(out)])
    assert rc == 1
    assert match in _one_line_error(capsys.readouterr().err)
    assert not out.exists()  # nothing written


def test_per_point_options_need_per_point(points_csv, tmp_path, capsys):
    rc = main(["spectrum", str(points_csv), "--at-frequency", "3", "-o", str(tmp_path / "out")])
    assert rc == 1
    assert "--at-frequency: only used with --per-point" in _one_line_error(capsys.readouterr().err)
