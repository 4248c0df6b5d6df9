"""The demo end to end (one full run, module-scoped), its report against ground truth, and the CLI."""

from __future__ import annotations

import csv
import json
import logging
import re
import time

import numpy as np
import pytest

from optivib import OptivibError
from optivib.cli.main import main
from optivib.io import open_video
from optivib.report import DemoConfig, plot_displacement, run_demo
from optivib.report._demo import demo_scene


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The one full run of the suite (8 s at 100 fps, 640x480), with the warnings it logged."""
    out = tmp_path_factory.mktemp("demo")
    calls = []
    warned = _Warnings()
    logging.getLogger("optivib").addHandler(warned)
    t0 = time.perf_counter()
    try:
        res = run_demo(out, seed=0, progress=lambda d, t: calls.append((d, t)))
    finally:
        logging.getLogger("optivib").removeHandler(warned)
    return res, time.perf_counter() - t0, calls, warned.messages


class _Warnings(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages = []

    def emit(self, record):
        self.messages.append(record.getMessage())


def _table(path):
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    head = rows[0]
    return {h: [r[i] for r in rows[1:]] for i, h in enumerate(head)}


def _independent_errors(targets_csv, truth_csv):
    """Errors of dx_mm, dy_mm computed from the two CSV files without optivib."""
    m, t = _table(targets_csv), _table(truth_csv)
    frame = np.array(m["frame"], int)
    valid = np.array(m["valid"]) == "1"
    d = np.c_[np.array(m["dx_mm"], float), np.array(m["dy_mm"], float)]
    sig = np.array(m["sigma_mm"], float)
    true_by_frame = dict(zip(np.array(t["frame"], int), zip(np.array(t["dx_mm"], float), np.array(t["dy_mm"], float))))
    true = np.array([true_by_frame[f] for f in frame])
    true = true - true[0]  # displacements relative to the first measured frame
    e = (d - true)[valid]
    s = sig[valid]
    return {"bias": e.mean(0), "rms": np.sqrt((e ** 2).mean(0)), "about": e.std(0), "max": np.abs(e).max(0),
            "median_sigma": np.median(s), "honesty": (e / s[:, None]).std(0), "fraction": valid.mean(),
            "n_valid": int(valid.sum()), "n": valid.size}


def _parse_rows(md: str, unit: str) -> dict[str, list[str]]:
    """The x and y rows of the error table in ``unit`` of summary.md."""
    lines = md.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"| axis | bias ({unit})"))
    rows = {}
    for line in lines[start + 2:start + 4]:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        rows[cells[0]] = cells[1:]
    return rows


def test_demo_runs_within_budget_and_writes_the_report(demo):
    res, wall_s, calls, _ = demo
    # The budget is 60 s on 2 idle cores (measured: 16 s); allow twice that so a
    # busy machine does not fail the suite, while a regression to minutes is caught.
    assert wall_s < 120, wall_s
    n = res.config.n_frames
    assert calls[-1] == (2 * n, 2 * n) and all(b[0] >= a[0] for a, b in zip(calls, calls[1:]))
    for key in ("video", "truth", "points", "targets", "run", "displacement_png", "spectrum_png", "summary", "json"):
        assert res.files[key].is_file() and res.files[key].stat().st_size > 0, key
    assert res.files["video"].suffix == ".mp4"
    assert not [p for p in res.outdir.iterdir() if p.name.startswith(".")]  # no temporary files left
    for png in ("displacement_png", "spectrum_png"):
        assert res.files[png].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    info = json.loads(res.files["run"].read_text())
    assert info["complete"] is True and info["frames"]["tracked"] == n
    assert info["input"]["kind"] == "container"  # the decode path, not the renderer


def test_demo_warns_of_nothing(demo):
    """The demo is the case that works: band-limited optics, a motion over many pixels.  Its first output
    was once a warning about a small motion's pixel locking that its 53 px motion cannot have."""
    assert demo[3] == []


def test_video_decodes_to_the_rendered_frames(demo):
    # The default encoding is lossless (x264 crf 0), so the effect of compression on
    # the errors below is zero; checked on the first and some later frames.
    res, *_ = demo
    scene = demo_scene(res.config, res.seed)
    frames = list(open_video(res.files["video"], stop=3)) + list(open_video(res.files["video"], start=500, stop=502))
    for f in frames:
        np.testing.assert_array_equal(f.image, scene.render(f.index))
        assert f.t_s == pytest.approx(f.index / res.config.fps_hz, abs=1e-9)


def test_vertical_error_is_within_the_reported_sigma(demo):
    res, *_ = demo
    c = res.comparison_mm
    sigma = c.median_sigma
    assert c.fraction_valid == 1.0
    # An honest sigma makes the frame-to-frame scatter equal sigma: 800 frames
    # estimate it to 2.5 %, and sigma itself varies a little from frame to frame.
    assert c.rms_about_mean[1] <= 1.2 * sigma
    assert 0.9 <= c.sigma_honesty[1] <= 1.1  # +-4 standard errors of a std from 800 samples
    # RMS^2 = scatter^2 + datum^2, where the datum (error of the reference frame,
    # the bias) is one draw of about N(0, sigma^2): RMS <= 2 sigma unless |datum| > 1.7
    # sigma (9 % of seeds; this seed's is 0.66 sigma).  Compression adds nothing:
    # the video is lossless (test above).
    assert abs(c.bias[1]) <= 3 * sigma
    assert c.rms[1] <= 2 * sigma + 0.0
    # sigma is sub-pixel: a few thousandths of a pixel at this noise and marker size
    assert 0.0005 < sigma / res.config.mm_per_px < 0.005
    # no tracker beats the Cramer-Rao bound of the pixels it uses (sampling error of
    # a std from 800 frames: 2.5 %), and fewer pixels inform less than the whole frame
    assert np.all(res.crlb_window_px >= res.crlb_px)
    assert np.all(res.comparison_px.rms_about_mean >= 0.95 * res.crlb_window_px)


def test_modal_frequencies_within_one_percent(demo):
    # The free vibration after the stop (3.5 s, 350 samples) gives bins of
    # df = 100/350 = 0.286 Hz, so 1 % is 0.11 bin at 3.2 Hz and 0.41 bin at 11.7 Hz:
    # the test needs the interpolation between bins (the nearest bin alone can be
    # 0.14 Hz = 4.5 % off at 3.2 Hz).  The damped-transient bias of the estimate,
    # seen on the true signal, is 0.04 % and 0.28 %.
    res, *_ = demo
    assert res.spectrum.n_samples == 350
    assert res.spectrum.df_hz == pytest.approx(100 / 350)
    f_n = np.array([3.2, 11.7])
    np.testing.assert_array_equal(res.modal_f_hz, f_n)
    assert np.all(np.abs(res.matched_f_hz - f_n) <= 0.01 * f_n), res.matched_f_hz
    # the measurement adds almost nothing to the method's bias (noise 0.003 mm vs modes of mm)
    true_match = np.array([res.true_peaks.f_hz[np.argmin(np.abs(res.true_peaks.f_hz - f))] for f in f_n])
    assert np.all(np.abs(res.matched_f_hz - true_match) <= 0.001 * f_n)


def test_summary_table_holds_numbers_recomputed_from_the_csv_files(demo):
    res, *_ = demo
    md = res.files["summary"].read_text(encoding="utf-8")
    ref = _independent_errors(res.files["targets"], res.files["truth"])
    rows = _parse_rows(md, "mm")
    assert set(rows) == {"x", "y"}
    for a, axis in enumerate("xy"):
        cells = rows[axis]
        got = [float(v) for v in cells[:6]]
        want = [ref["bias"][a], ref["rms"][a], ref["about"][a], ref["max"][a], ref["median_sigma"], ref["honesty"][a]]
        # printed to 4 significant digits: relative rounding at most 5e-4
        np.testing.assert_allclose(got, want, rtol=6e-4, atol=0)
        m = re.fullmatch(r"([0-9.]+) \((\d+)/(\d+)\)", cells[6])
        assert m and float(m.group(1)) == pytest.approx(ref["fraction"], rel=6e-4)
        assert (int(m.group(2)), int(m.group(3))) == (ref["n_valid"], ref["n"])
    # the pixel table is the mm one divided by the scale
    px = _parse_rows(md, "px")
    for axis in "xy":
        np.testing.assert_allclose([float(v) for v in px[axis][:4]],
                                   [float(v) / res.config.mm_per_px for v in rows[axis][:4]], rtol=2e-3)
    # the modal-frequency table: true and detected frequencies as the result holds them
    modes = re.findall(r"^\| (\d) \| ([0-9.]+) \| ([0-9.]+) \| ([0-9.]+) \| ([+-][0-9.]+) \| ([0-9.]+) \|$", md, re.M)
    assert len(modes) == 2
    for (i, f, z, fm, err, ft), f_true, f_meas in zip(modes, res.modal_f_hz, res.matched_f_hz):
        assert float(f) == f_true and float(z) == 0.02
        assert float(fm) == pytest.approx(f_meas, abs=5e-5)
        assert float(err) == pytest.approx(100 * (f_meas - f_true) / f_true, abs=5e-4)
    # settings and how to reproduce
    assert "640 x 480 px" in md and "2.5 mm/px" in md and "optivib demo -o" in md
    assert "optivib track recording.mp4 --board 3x3 --scale 2.5" in md
    record = json.loads(res.files["json"].read_text())
    assert record["errors_mm"]["rms"][1] == pytest.approx(ref["rms"][1], rel=1e-9)


def test_cli_demo_quiet_prints_only_the_report_and_passes_its_options(demo, tmp_path, capsys, monkeypatch):
    # The CLI is a thin wrapper over run_demo (the fixture's full run); its options reach the config, and the
    # summary's reproduce line names the non-default ones.
    import dataclasses

    import optivib.report._demo as mod

    res, *_ = demo
    seen = {}

    def fake(outdir, *, seed, config, progress):
        seen.update(seed=seed, config=config)
        return res

    monkeypatch.setattr(mod, "run_demo", fake)
    assert main(["-q", "demo", "-o", str(tmp_path / "cli"), "--duration", "2", "--seed", "1"]) == 0
    text = capsys.readouterr().out.strip().splitlines()
    assert text == [f"report: {res.files['report']} (and {res.files['summary']})"]  # -q: only where the report is
    assert seen["seed"] == 1 and seen["config"].duration_s == 2 and seen["config"].n_frames == 200
    short = dataclasses.replace(res, config=seen["config"], seed=1)
    md = mod._summary_markdown(short, demo_scene(seen["config"], seed=1))
    assert "2 s (200 frames)" in md and "--duration 2" in md and "--seed 1" in md
    full = res.files["summary"].read_text(encoding="utf-8")
    assert "8 s (800 frames)" in full and "--duration" not in full and "--seed 0" in full


def test_cli_demo_prints_a_three_line_summary(demo, tmp_path, capsys, monkeypatch):
    # Reuses the fixture's result: the CLI is a thin wrapper, the full run happens once.
    import optivib.report._demo as mod

    res, *_ = demo
    seen = {}

    def fake(outdir, *, seed, config, progress):
        seen.update(outdir=outdir, seed=seed, config=config)
        return res

    monkeypatch.setattr(mod, "run_demo", fake)
    assert main(["demo", "-o", str(tmp_path / "x"), "--crf", "12"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0] == f"report: {res.files['report']} (and {res.files['summary']})"
    assert len(lines) == 4
    assert lines[1].startswith("dy error ") and "800/800 frames valid" in lines[1]
    assert lines[2].startswith("modes: 3.2 Hz -> 3.20") and "11.7 Hz -> 11.6" in lines[2]
    assert seen["config"].crf == 12 and seen["seed"] == 0 and seen["outdir"] == str(tmp_path / "x")
    assert main(["demo", "--codec", "ffv1", "-o", str(tmp_path / "y")]) == 0
    assert seen["config"].codec == "ffv1" and seen["config"].video_name.endswith(".mkv")


@pytest.mark.parametrize("args, match", [(["--duration", "0.2"], "at least"), (["--duration", "-1"], "positive"),
                                         (["--crf", "60"], "0..51")])
def test_cli_demo_bad_options(tmp_path, capsys, args, match):
    assert main(["demo", "-o", str(tmp_path / "z"), *args]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("optivib demo: error:") and match in err and "\n" not in err


def test_config_errors():
    with pytest.raises(OptivibError, match="inside"):
        DemoConfig(motion_start_s=5.0, motion_stop_s=4.0).check()
    with pytest.raises(OptivibError, match="one entry per mode"):
        DemoConfig(start_amplitude_mm=(1.0,)).check()


def test_plot_displacement(tmp_path):
    t = np.arange(300) / 100.0
    true = 5 * np.sin(2 * np.pi * 3.2 * t)
    meas = true + 0.01 * np.cos(7 * t)
    meas[100:110] = np.nan  # invalid samples: a gap
    fig = plot_displacement(t, meas, 0.02, truth=true, path=tmp_path / "d.png", ylabel="dy (mm)")
    assert (tmp_path / "d.png").read_bytes()[:4] == b"\x89PNG"
    ax, ax_e = fig.axes
    np.testing.assert_array_equal(ax.lines[0].get_ydata(), meas)
    np.testing.assert_array_equal(ax.lines[1].get_ydata(), true)
    np.testing.assert_allclose(ax_e.lines[0].get_ydata(), meas - true)
    band = ax_e.collections[0].get_paths()[0].vertices[:, 1]
    assert band.max() == pytest.approx(0.04) and band.min() == pytest.approx(-0.04)  # +-2 sigma
    assert len(plot_displacement(t, meas, np.full(300, 0.02)).axes) == 1  # without truth: one panel
    for kwargs, match in [(dict(sigma=-1.0), ">= 0"), (dict(truth=true[:5]), "truth"),
                          (dict(path=tmp_path / "d.xyz"), "unsupported"),
                          (dict(path=tmp_path / "no" / "d.png"), "exist")]:
        args = dict(t_s=t, measured=meas, sigma=0.02) | kwargs
        with pytest.raises(OptivibError, match=match):
            plot_displacement(**args)
    with pytest.raises(OptivibError, match="one length"):
        plot_displacement(t, meas[:10], 0.02)


def test_contact_sensors_reference_alignment_and_fusion(demo):
    res, *_ = demo
    s = res.sensors
    for key in ("encoders", "imu", "reference", "fused", "overlay_png", "difference_png"):
        assert res.files[key].is_file() and res.files[key].stat().st_size > 0, key
    # the sensors' clock runs 0.137 s ahead: recovered within 1 ms (acceptance) and within 5 of its own sigmas
    assert abs(s.offset_s - s.true_offset_s) < 1e-3
    assert abs(s.offset_s - s.true_offset_s) < 5 * s.sigma_offset_s
    e = s.errors_mm
    # fused camera + IMU beats the camera alone (interpolated to 500 Hz) and the encoder + IMU reference
    assert e["fused"] < e["camera"] and e["fused"] < e["reference"]
    # the IMU alone cannot see the 120 mm lift (below its band)
    assert e["imu_only"] > 10.0
    # the IMU's z axis leans 20 deg: rotating it into the world frame lowers the vertical vibration error
    assert s.vib_errors_mm["rotated"] < s.vib_errors_mm["raw"]
    # camera against the reference: strongly correlated, residual about the encoders' noise level (< 1 mm)
    assert s.comparison.correlation > 0.999 and s.comparison.std < 1.0
    md = res.files["summary"].read_text(encoding="utf-8")
    assert "## Camera against the contact sensors" in md and f"{s.errors_mm['fused']:.4f}" in md
    record = json.loads(res.files["json"].read_text())
    assert record["sensors"]["offset_s"] == pytest.approx(s.offset_s)


def test_cli_compare_on_the_demo_files(demo, tmp_path, capsys):
    """The user's path: optivib compare of the camera's dy (down) against the reference Z (up)."""
    res, *_ = demo
    out = tmp_path / "cmp"
    code = main(["-q", "compare", str(res.files["targets"]), str(res.files["reference"]), "--vision-column", "dy_mm",
                 "--reference-column", "Z_mm", "--vision-sign", "-1", "--band", "2", "25", "-o", str(out)])
    _, err = capsys.readouterr()
    assert code == 0, err
    stats = json.loads((out / "stats.json").read_text())
    # the offset from the camera against the (encoder-noisy) reference: within 1 ms of the truth (0.137 s)
    assert abs(stats["offset"]["offset_s"] - res.sensors.true_offset_s) < 1e-3
    assert stats["statistics"]["correlation"] > 0.999
    assert stats["vision"]["sign"] == -1


def test_six_dof_fusion_section(demo):
    res, *_ = demo
    scene, pose = res.pose
    for key in ("pose_trajectories_png", "pose_dof_png"):
        assert res.files[key].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    e = pose.errors_both
    assert np.all(e["fused"].rms <= np.minimum(e["slam"].rms, e["marker"].rms) * 1.02)  # see tests/pose
    md = res.files["summary"].read_text(encoding="utf-8")
    assert "## 6-DOF TCP pose" in md and "HALT" in md
    # the error tables are sub-sections of the pose section, not sections of their own (issue 16)
    assert "\n### Mean absolute errors (against " in md and "\n## Mean absolute errors" not in md
    record = json.loads(res.files["json"].read_text())
    assert record["pose"]["lever_m"] == pytest.approx(list(pose.lever.l_m))
