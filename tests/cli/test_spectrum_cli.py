"""``optivib spectrum`` end to end, through ``optivib.cli.main.main``."""

import csv
import json
import os
import sys

import numpy as np
import pytest

from optivib.cli.main import main

HEADER = "frame,t_s,target,x_px,y_px,dx_px,dy_px,sigma_px,valid,dx_mm,dy_mm,sigma_mm"
FS_HZ = 60.0
N = 600  # 10 s
TONES = {"left": [(2.37, 1.5), (11.13, 0.4)], "right": [(5.55, 0.8), (17.2, 0.25)]}
OUTPUTS = {"spectrum.csv", "spectrum_welch.csv", "peaks.csv", "spectrum.png", "spectrum.json"}


@pytest.fixture
def targets_csv(tmp_path):
    """Two targets as ``optivib track`` writes them, with a 2-frame dropout in 'right'."""
    rng = np.random.default_rng(2024)
    t_s = np.arange(N) / FS_HZ
    lines = [HEADER]
    for name, tones in TONES.items():
        dy = sum(a * np.sin(2 * np.pi * f * t_s + 0.5) for f, a in tones) + rng.normal(0, 0.01, N)
        for i in range(N):
            if name == "right" and i in (300, 301):
                lines.append(f"{i},{t_s[i]:.6f},{name},nan,nan,nan,nan,nan,0,nan,nan,nan")
            else:
                lines.append(f"{i},{t_s[i]:.6f},{name},320.0,{240 + 10 * dy[i]:.5f},0.0,{10 * dy[i]:.5f},"
                             f"0.02,1,0.0,{dy[i]:.6f},0.002")
    p = tmp_path / "targets.csv"
    p.write_text("\n".join(lines) + "\n")
    return p


def _read_csv(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array(rows[1:], dtype=float)


def _one_line_error(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert "Traceback" not in err
    assert lines[0].startswith("optivib spectrum: error: ")
    return lines[0]


def test_end_to_end(targets_csv, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["spectrum", str(targets_csv), "--target", "right", "--peaks", "3", "-o", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert {p.name for p in out.iterdir()} == OUTPUTS  # and no temporary files left behind

    header, spec = _read_csv(out / "spectrum.csv")
    assert header == ["f_hz", "amplitude_mm", "asd_fft_mm_per_sqrt_hz"]
    assert spec.shape == (N // 2 + 1, 3)
    # t_s is written with 1 us resolution: the rate is known to ~1e-6 / 10 s
    np.testing.assert_allclose(spec[:, 0], np.arange(N // 2 + 1) * FS_HZ / N, rtol=1e-6)
    # the 0.8 mm tone at 5.55 Hz sits half-way between bins: the raw spectrum shows it
    # scalloped by Hann's 1.42 dB (0.85), the peak table corrected
    k = int(np.argmax(spec[:, 1]))
    assert spec[k, 1] == pytest.approx(0.8 * 0.8488, rel=0.02)

    header, welch = _read_csv(out / "spectrum_welch.csv")
    assert header == ["f_hz", "asd_welch_mm_per_sqrt_hz"]
    assert welch.shape == (128 // 2 + 1, 2)  # default nperseg: largest power of two <= N/4
    # broadband level: white noise of 0.01 mm -> 0.01 * sqrt(2/60) = 1.8e-3 mm/sqrt(Hz), within
    # the Welch scatter (8 segments: ~35 % per bin, so the median over 30 bins is within ~20 %)
    band = (welch[:, 0] > 20) & (welch[:, 0] < 28)
    assert np.median(welch[band, 1]) == pytest.approx(0.01 * np.sqrt(2 / FS_HZ), rel=0.25)

    header, peaks = _read_csv(out / "peaks.csv")
    assert header == ["rank", "f_hz", "amplitude_mm"]
    assert peaks[:, 0].tolist() == [1, 2]  # only two tones stand above the noise
    np.testing.assert_allclose(peaks[:, 1], [5.55, 17.2], rtol=1e-3)
    # amplitude tolerance: noise 0.01 mm -> std 0.01 sqrt(3/600)/0.85 = 8e-4 mm; the linearly
    # filled 2-frame gap removes about 2/600 of the record (0.3 %)
    np.testing.assert_allclose(peaks[:, 2], [0.8, 0.25], atol=0.006)

    png = (out / "spectrum.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000

    run = json.loads((out / "spectrum.json").read_text())
    assert run["target"] == "right" and run["column"] == "dy_mm" and run["window"] == "hann"
    assert run["n_samples"] == N and run["nperseg"] == 128 and run["n_interpolated"] == 2
    assert run["fs_hz"] == pytest.approx(FS_HZ, rel=1e-6)
    assert run["versions"]["numpy"] == np.__version__

    table = captured.out.strip().splitlines()
    assert table[0].split() == ["rank", "f_hz", "amplitude_mm"]
    assert [float(r.split()[1]) for r in table[1:]] == pytest.approx([5.55, 17.2], rel=1e-3)
    # printed to a tenth of the 0.1 Hz bin, not to six decimals (issue 16)
    assert [r.split()[1] for r in table[1:]] == ["5.55", "17.20"]
    assert "2 invalid samples" in captured.err  # the gap is reported on stderr


def test_pixel_column_window_and_band(targets_csv, tmp_path, capsys):
    out = tmp_path / "px"
    rc = main(["spectrum", str(targets_csv), "--target", "left", "--column", "dy_px", "--window", "blackman",
               "--nperseg", "200", "--fmin", "5", "--fmax", "29", "-o", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    header, _ = _read_csv(out / "spectrum.csv")
    assert header == ["f_hz", "amplitude_px", "asd_fft_px_per_sqrt_hz"]
    header, welch = _read_csv(out / "spectrum_welch.csv")
    assert header == ["f_hz", "asd_welch_px_per_sqrt_hz"] and welch.shape == (101, 2)
    _, peaks = _read_csv(out / "peaks.csv")
    # 2.37 Hz is outside the band; 11.13 Hz at 10 px/mm * 0.4 mm = 4 px
    np.testing.assert_allclose(peaks[:, 1], [11.13], rtol=1e-3)
    np.testing.assert_allclose(peaks[:, 2], [4.0], rtol=0.01)
    assert json.loads((out / "spectrum.json").read_text())["window"] == "blackman"


def test_missing_file(tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["spectrum", str(tmp_path / "nope.csv"), "-o", str(out)])
    line = _one_line_error(capsys.readouterr().err)
    assert rc == 1
    assert "nope.csv: file not found" in line
    assert not out.exists()


def test_missing_column(targets_csv, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["spectrum", str(targets_csv), "--target", "left", "--column", "dz_mm", "-o", str(out)])
    line = _one_line_error(capsys.readouterr().err)
    assert rc == 1
    assert "no column 'dz_mm'" in line and "dy_mm" in line
    assert not out.exists()


def test_several_targets_none_chosen(targets_csv, tmp_path, capsys):
    rc = main(["spectrum", str(targets_csv), "-o", str(tmp_path / "out")])
    line = _one_line_error(capsys.readouterr().err)
    assert rc == 1 and "left, right" in line and "--target" in line
    assert not (tmp_path / "out").exists()


def test_output_folder_cannot_be_created(targets_csv, tmp_path, capsys):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder\n")
    rc = main(["spectrum", str(targets_csv), "--target", "left", "-o", str(blocker / "out")])
    line = _one_line_error(capsys.readouterr().err)
    assert rc == 1 and "cannot create output folder" in line
    rc = main(["spectrum", str(targets_csv), "--target", "left", "-o", str(blocker)])
    line = _one_line_error(capsys.readouterr().err)
    assert rc == 1 and "a_file: cannot create output folder" in line
    assert blocker.read_text() == "not a folder\n"


@pytest.mark.skipif(sys.platform == "win32" or os.geteuid() == 0, reason="root ignores folder permissions")
def test_output_folder_not_writable(targets_csv, tmp_path, capsys):
    out = tmp_path / "ro"
    out.mkdir()
    out.chmod(0o500)
    try:
        rc = main(["spectrum", str(targets_csv), "--target", "left", "-o", str(out)])
        line = _one_line_error(capsys.readouterr().err)
        assert rc == 1 and "not writable" in line
        assert list(out.iterdir()) == []
    finally:
        out.chmod(0o700)


def test_failure_while_writing_leaves_no_partial_output(targets_csv, tmp_path, capsys, monkeypatch):
    # the figure is written last: if it fails, the CSVs already complete must not appear either
    from matplotlib.figure import Figure

    def broken_savefig(self, *args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(Figure, "savefig", broken_savefig)
    out = tmp_path / "out"
    rc = main(["spectrum", str(targets_csv), "--target", "left", "-o", str(out)])
    err = capsys.readouterr().err
    assert rc != 0
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err and "disk full" in err
    assert list(out.iterdir()) == []


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--nperseg", "4"], "--nperseg 4: expected an integer >= 8"),
        (["--nperseg", "5000"], "nperseg 5000: expected an integer in [8, 600]"),
        (["--peaks", "0"], "--peaks 0: expected an integer >= 1"),
        (["--fmin", "-1"], "--fmin -1: expected a frequency >= 0"),
        (["--fmin", "10", "--fmax", "5"], "expected fmin < fmax"),
        (["--min-prominence", "0"], "--min-prominence 0: expected a positive ratio"),
    ],
)
def test_bad_options(targets_csv, tmp_path, capsys, args, match):
    out = tmp_path / "out"
    rc = main(["spectrum", str(targets_csv), "--target", "left", *args, "-o", str(out)])
    line = _one_line_error(capsys.readouterr().err)
    assert rc == 1 and match in line
    assert not out.exists()


def test_no_peaks_prints_only_the_header(tmp_path, capsys):
    rng = np.random.default_rng(0)
    p = tmp_path / "noise.csv"
    p.write_text("t_s,dy_mm\n" + "".join(f"{i / 50:.4f},{v:.6f}\n" for i, v in enumerate(rng.normal(size=500))))
    rc = main(["spectrum", str(p), "-o", str(tmp_path / "out")])
    captured = capsys.readouterr()
    assert rc == 0
    assert captured.out.strip().splitlines() == [f"{'rank':>4}  {'f_hz':>12}  {'amplitude_mm':>14}"]
    header, rows = _read_csv(tmp_path / "out" / "peaks.csv")
    assert header == ["rank", "f_hz", "amplitude_mm"] and rows.size == 0
    assert "no peak" in captured.err


def test_plot_spectrum_marks_and_labels_the_peaks(tmp_path):
    from optivib import OptivibError
    from optivib.report import plot_spectrum
    from optivib.signal import amplitude_spectrum, find_peaks

    t_s = np.arange(N) / FS_HZ
    s = amplitude_spectrum(np.sin(2 * np.pi * 2.37 * t_s) + 0.3 * np.sin(2 * np.pi * 11.13 * t_s), FS_HZ)
    p = find_peaks(s)
    fig = plot_spectrum(s, p, tmp_path / "fig.png", title="two tones")
    ax = fig.axes[0]
    assert [t.get_text() for t in ax.texts] == ["2.370 Hz", "11.130 Hz"]
    assert ax.get_yscale() == "log" and "mm/" in ax.get_ylabel()
    fft_line, welch_line, marks = ax.lines
    np.testing.assert_allclose(marks.get_xdata(), p.f_hz)
    np.testing.assert_allclose(welch_line.get_xdata(), s.f_welch_hz[1:])
    assert (tmp_path / "fig.png").read_bytes()[:4] == b"\x89PNG"
    assert [f.name for f in tmp_path.iterdir()] == ["fig.png"]
    with pytest.raises(OptivibError, match="unsupported figure format"):
        plot_spectrum(s, p, tmp_path / "fig.xyz")
    with pytest.raises(OptivibError, match="does not exist"):
        plot_spectrum(s, p, tmp_path / "missing" / "fig.png")


# ---- --damping -------------------------------------------------------------------------------

DAMPING_HEADER = ["f_hz", "sigma_f_hz", "zeta", "sigma_zeta", "zeta_log_decrement", "sigma_zeta_log_decrement",
                  "zeta_half_power", "t_start_s", "t_stop_s", "n_cycles", "amplitude_px", "consistent"]
#: a footbridge-like record: quiet for 3 s, then an impulse rings down two modes, 40 s at 60 Hz
MODES = [(1.8, 0.01, 8.0), (5.3, 0.03, 4.0)]  # f_hz, zeta, amplitude in px
T_IMPULSE_S = 3.0


def _free_decay_px(t_s, modes=MODES, t0_s=T_IMPULSE_S):
    x = np.zeros_like(t_s)
    for (f, z, a), ph in zip(modes, (0.3, 1.1)):
        wn, tau = 2 * np.pi * f, t_s - t0_s
        x += np.where(tau >= 0, a * np.exp(-z * wn * tau) * np.cos(wn * np.sqrt(1 - z * z) * tau + ph), 0.0)
    return x


def _write_targets(path, dy_px, t_s):
    # raw pixel coordinates: frequencies and damping ratios need no calibration (the paper, Sec. 4)
    lines = ["frame,t_s,target,x_px,y_px,dy_px,valid"]
    lines += [f"{i},{t:.6f},T1,320.0,{240 + v:.5f},{v:.5f},1" for i, (t, v) in enumerate(zip(t_s, dy_px))]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def decay_csv(tmp_path):
    t_s = np.arange(int(40 * FS_HZ)) / FS_HZ
    dy = _free_decay_px(t_s) + np.random.default_rng(77).normal(0.0, 0.05, t_s.size)  # 0.05 px noise
    return _write_targets(tmp_path / "targets.csv", dy, t_s)


def test_damping_end_to_end(decay_csv, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["spectrum", str(decay_csv), "--column", "dy_px", "--damping-f", "1.8", "--damping-f", "5.3",
               "-o", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert {p.name for p in out.iterdir()} == OUTPUTS | {"damping.csv", "decay.png"}

    header, rows = _read_csv(out / "damping.csv")
    assert header == DAMPING_HEADER
    assert rows.shape == (2, len(DAMPING_HEADER))
    col = {name: rows[:, i] for i, name in enumerate(header)}
    for k, (f, z, _) in enumerate(MODES):
        # one record: the truth within 3 of the reported sigmas (0.27 % each to fail by chance;
        # the sigmas' honesty is tested by Monte Carlo in tests/signal/test_signal_damping.py)
        assert abs(col["zeta"][k] - z) <= 3 * col["sigma_zeta"][k]
        assert abs(col["f_hz"][k] - f) <= 3 * col["sigma_f_hz"][k]
        # and the sigmas are informative: below 15 % of zeta and 0.2 % of f
        assert col["sigma_zeta"][k] < 0.15 * z and col["sigma_f_hz"][k] < 2e-3 * f
        assert abs(col["zeta_log_decrement"][k] - z) <= 3 * np.hypot(col["sigma_zeta_log_decrement"][k],
                                                                   col["sigma_zeta"][k])
        # the window lies in the free decay and holds many cycles
        assert T_IMPULSE_S < col["t_start_s"][k] < col["t_stop_s"][k] <= 40.0
        assert col["n_cycles"][k] > 5 and col["consistent"][k] == 1
    # amplitude at the window start, in px: 8 px decayed at zeta 2 pi f from the impulse, within 2 %
    # (the 0.05 px noise makes ~0.3 %)
    a1 = 8.0 * np.exp(-0.01 * 2 * np.pi * 1.8 * (col["t_start_s"][0] - T_IMPULSE_S))
    assert col["amplitude_px"][0] == pytest.approx(a1, rel=0.02)

    png = (out / "decay.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000

    run = json.loads((out / "spectrum.json").read_text())
    modes = run["damping"]["modes"]
    assert run["damping"]["f_hz_requested"] == [1.8, 5.3] and run["damping"]["decay_start_s"] is None
    assert [m["zeta"] for m in modes] == pytest.approx(col["zeta"].tolist(), rel=1e-9)
    assert all(m["unit"] == "px" and m["fit_signal"] == "bandpassed" and m["notes"] for m in modes)

    table = captured.out.strip().splitlines()
    i = table.index("")
    assert table[i + 1].split()[:4] == ["f_hz", "sigma_f_hz", "zeta", "sigma_zeta"]
    assert [float(r.split()[2]) for r in table[i + 2:]] == pytest.approx(col["zeta"].tolist(), abs=1e-5)


def test_damping_of_the_reported_peaks_with_a_given_window(decay_csv, tmp_path, capsys):
    out = tmp_path / "out"
    rc = main(["spectrum", str(decay_csv), "--column", "dy_px", "--damping", "--fmax", "3",
               "--decay-start", "5", "--decay-stop", "30", "-o", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    _, peaks = _read_csv(out / "peaks.csv")
    header, rows = _read_csv(out / "damping.csv")
    col = {name: rows[:, i] for i, name in enumerate(header)}
    # one row per reported peak (the 1.8 Hz mode below --fmax 3)
    assert rows.shape[0] == peaks.shape[0] == 1
    assert abs(col["f_hz"][0] - 1.8) <= 3 * col["sigma_f_hz"][0]
    assert abs(col["zeta"][0] - 0.01) <= 3 * col["sigma_zeta"][0]
    # the given window is used: it ends at 30 s (10 s before the end: no filter settling needed)
    # and starts at 5 s, for the band-passed fit (the second mode is present) once the band-pass
    # has settled after the given start
    run = json.loads((out / "spectrum.json").read_text())
    assert run["damping"]["decay_start_s"] == 5.0 and run["damping"]["decay_stop_s"] == 30.0
    mode = run["damping"]["modes"][0]
    assert mode["fit_signal"] == "bandpassed" and 0 < mode["settle_s"] < 5
    assert col["t_start_s"][0] == pytest.approx(5.0 + mode["settle_s"], abs=1 / FS_HZ)
    assert col["t_stop_s"][0] == pytest.approx(30.0, abs=1 / FS_HZ)


def test_damping_skips_a_forced_tone_among_the_peaks(tmp_path, capsys):
    # a steady 7 Hz machine tone throughout, plus the free decay: the tone has no decay and is
    # skipped with a warning, the mode is estimated
    t_s = np.arange(int(40 * FS_HZ)) / FS_HZ
    dy = _free_decay_px(t_s, modes=MODES[:1]) + 2.0 * np.sin(2 * np.pi * 7.0 * t_s)
    dy += np.random.default_rng(5).normal(0.0, 0.05, t_s.size)
    csv_path = _write_targets(tmp_path / "targets.csv", dy, t_s)
    rc = main(["spectrum", str(csv_path), "--column", "dy_px", "--damping", "-o", str(tmp_path / "out")])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    _, rows = _read_csv(tmp_path / "out" / "damping.csv")
    assert rows.shape[0] == 1 and abs(rows[0, 0] - 1.8) < 0.01
    assert "peak at 7 Hz skipped" in captured.err and "no decay found" in captured.err


@pytest.mark.parametrize(
    ("args", "match"),
    [
        (["--damping-f", "40"], "--damping-f 40: expected a frequency between 0 and 30 Hz (fs/2)"),
        (["--damping-f", "0"], "--damping-f 0: expected a frequency > 0 in Hz"),
        (["--damping", "--decay-start", "12", "--decay-stop", "8"],
         "--decay-start 12 --decay-stop 8: expected start < stop"),
        (["--damping", "--decay-start", "99"], "--decay-start 99: expected a time inside the record"),
        (["--damping-f", "1.8", "--decay-start", "10", "--decay-stop", "10.5"], "decay too short"),
        (["--damping-f", "1.8", "--decay-start", "39.5"], "too close to the end of the record"),
        (["--damping-f", "1.8", "--damping-bandwidth", "-1"], "--damping-bandwidth -1: expected a bandwidth > 0"),
        (["--damping-f", "1.8", "--damping-bandwidth", "5"], "the band -0.7-4.3 Hz around 1.8 Hz must lie inside"),
        (["--decay-start", "5"], "--decay-start: only used with --damping or --damping-f"),
    ],
)
def test_damping_bad_options(decay_csv, tmp_path, capsys, args, match):
    out = tmp_path / "out"
    rc = main(["spectrum", str(decay_csv), "--column", "dy_px", *args, "-o", str(out)])
    line = _one_line_error(capsys.readouterr().err)
    assert rc == 1 and match in line
    assert not out.exists()  # nothing written when the damping fails


def test_damping_no_decay_found(tmp_path, capsys):
    # a steady tone has a spectral peak but no free decay
    t_s = np.arange(int(30 * FS_HZ)) / FS_HZ
    dy = 5.0 * np.cos(2 * np.pi * 1.8 * t_s) + np.random.default_rng(1).normal(0.0, 0.05, t_s.size)
    csv_path = _write_targets(tmp_path / "targets.csv", dy, t_s)
    for args in (["--damping"], ["--damping-f", "1.8"]):
        out = tmp_path / "out"
        rc = main(["spectrum", str(csv_path), "--column", "dy_px", *args, "-o", str(out)])
        line = _one_line_error(capsys.readouterr().err)
        assert rc == 1 and "no decay found at 1.8 Hz" in line
        assert not out.exists()


def test_damping_without_peaks(tmp_path, capsys):
    rng = np.random.default_rng(0)
    p = tmp_path / "noise.csv"
    p.write_text("t_s,dy_mm\n" + "".join(f"{i / 50:.4f},{v:.6f}\n" for i, v in enumerate(rng.normal(size=500))))
    rc = main(["spectrum", str(p), "--damping", "-o", str(tmp_path / "out")])
    line = _one_line_error(capsys.readouterr().err)
    assert rc == 1 and "--damping: no spectral peak to estimate damping for" in line
    assert not (tmp_path / "out").exists()


def test_plot_decay_draws_signal_fit_and_envelopes(tmp_path):
    from optivib.report._spectrum_plots import plot_decay
    from optivib.signal import estimate_damping

    t_s = np.arange(int(40 * FS_HZ)) / FS_HZ
    x = _free_decay_px(t_s) + np.random.default_rng(3).normal(0.0, 0.05, t_s.size)
    ds = [estimate_damping(t_s, x, f_hz=f, unit="px") for f, _, _ in MODES]
    fig = plot_decay(t_s, x, ds, tmp_path / "decay.png")
    assert len(fig.axes) == 4
    ax, axl = fig.axes[0], fig.axes[1]
    signal, fit, env_hi, env_lo = ax.lines
    # the fitted decay is drawn over the window and follows the fit; the envelopes bound it
    np.testing.assert_allclose(fit.get_xdata()[[0, -1]], [ds[0].t_start_s, ds[0].t_stop_s], atol=1 / FS_HZ)
    np.testing.assert_allclose(fit.get_ydata(), ds[0].model(fit.get_xdata()), rtol=1e-12)
    assert np.all(np.abs(fit.get_ydata() - ds[0].offset) <= env_hi.get_ydata() - ds[0].offset + 1e-12)
    assert axl.get_yscale() == "log" and "px" in axl.get_ylabel()
    hilbert, fitted_env, peaks = axl.lines
    np.testing.assert_allclose(peaks.get_xdata(), ds[0].peak_t_s)
    assert (tmp_path / "decay.png").read_bytes()[:4] == b"\x89PNG"
