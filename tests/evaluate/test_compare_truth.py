"""compare_to_truth on constructed measurements whose statistics are known in closed form."""

from __future__ import annotations

import numpy as np
import pytest

from optivib import OptivibError
from optivib.evaluate import Comparison, compare_to_truth
from optivib.io._tables import TARGETS_COLUMNS
from optivib.synth import CheckerboardTarget, Scene, sinusoid, write_ground_truth, write_npy

SCALE = 2.5  # mm/px


def _scene(n=40):
    tg = CheckerboardTarget(center_xy_px=(40.3, 31.1), squares=(4, 4), square_px=7.0,
                            trajectory=sinusoid((2.0, 1.2), (1.1, 2.3), (0.2, 0.9)))
    return Scene(image_shape=(64, 80), targets=(tg,), n_frames=n, fps_hz=20.0, noise_sigma=2.0)


def _write_measured(path, scene, frames, err_px, sigma_px, valid, *, with_mm=True, target="marker",
                    extra_rows=()):
    """A targets.csv whose positions are truth + err_px; displacements relative to frames[0]."""
    xy = scene.target_xy_px()[frames] + err_px
    d = xy - xy[0]
    header = list(TARGETS_COLUMNS) + (["dx_mm", "dy_mm", "sigma_mm"] if with_mm else [])
    lines = [",".join(header)]
    for i, f in enumerate(frames):
        ok = bool(valid[i])
        vals = [xy[i, 0], xy[i, 1], d[i, 0], d[i, 1]] if ok else [np.nan] * 4
        row = [str(int(f)), repr(float(f / scene.fps_hz)), target] + [repr(float(v)) for v in vals]
        row += [repr(float(sigma_px[i])) if ok else "nan", "1" if ok else "0", "ok" if ok else "lk_failed"]
        if with_mm:
            row += [repr(float(v * SCALE)) for v in vals[2:]] + [repr(float(sigma_px[i] * SCALE)) if ok else "nan"]
        lines.append(",".join(row))
    lines += list(extra_rows)
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture()
def case(tmp_path):
    """Frames 3..38, error b + a (-1)^k per axis, sigma = a / 2 (so std(e / sigma) = 2), frames 10, 11 invalid."""
    sc = _scene()
    frames = np.arange(3, 39)
    k = np.arange(frames.size)
    b = np.array([0.05, -0.02])
    a = np.array([0.01, 0.004])
    err = b + a * ((-1.0) ** k)[:, None]
    sigma = np.full(frames.size, 0.005)
    valid = ~np.isin(frames, [10, 11])
    meas = _write_measured(tmp_path / "targets.csv", sc, frames, err, sigma, valid)
    truth = write_ground_truth(sc, tmp_path / "truth.csv", mm_per_px=SCALE)
    return sc, frames, err, sigma, valid, meas, truth, b, a


def test_position_statistics_in_closed_form(case):
    sc, frames, err, sigma, valid, meas, truth, b, a = case
    c = compare_to_truth(meas, truth, quantity="position")
    assert isinstance(c, Comparison)
    e = err[valid]
    # 34 valid frames, alternating signs: 17 of each, so the mean is b and the scatter a
    np.testing.assert_allclose(c.bias, b, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.rms_about_mean, a, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.rms, np.sqrt(b ** 2 + a ** 2), rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.max_abs, np.abs(e).max(axis=0), rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.max_abs, np.abs(b) + a, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.sigma_honesty, a / 0.005, rtol=0, atol=1e-9)  # [2, 0.8]
    assert c.n_valid == 34 and c.n_frames == 36
    assert c.fraction_valid == pytest.approx(34 / 36, abs=1e-15)
    assert c.median_sigma == pytest.approx(0.005, abs=1e-15)
    assert c.reference_frame == 3
    assert np.all(np.isnan(c.error[~valid])) and not c.valid[~valid].any()
    np.testing.assert_array_equal(c.frame, frames)


def test_displacement_removes_the_datum_and_mm_scales(case):
    sc, frames, err, sigma, valid, meas, truth, b, a = case
    # displacement relative to frame 3, whose own error err[0] = b + a is the datum
    c = compare_to_truth(meas, truth)
    np.testing.assert_allclose(c.bias, b - (b + a), rtol=0, atol=1e-12)  # = -a
    np.testing.assert_allclose(c.rms_about_mean, a, rtol=0, atol=1e-12)
    np.testing.assert_allclose(c.max_abs, 2 * a, rtol=0, atol=1e-12)
    cm = compare_to_truth(meas, truth, unit="mm")
    assert cm.unit == "mm"
    for name in ("bias", "rms", "rms_about_mean", "max_abs"):
        np.testing.assert_allclose(getattr(cm, name), SCALE * getattr(c, name), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(cm.sigma_honesty, c.sigma_honesty, rtol=1e-9)
    # a Scene as truth gives the same numbers as its CSV
    cs = compare_to_truth(meas, sc, unit="mm", mm_per_px=SCALE)
    np.testing.assert_allclose(cs.rms, cm.rms, rtol=1e-9, atol=1e-13)


def test_markdown_table_holds_the_numbers(case):
    *_, meas, truth, b, a = case
    c = compare_to_truth(meas, truth, unit="mm")
    md = c.to_markdown(digits=6)
    lines = md.splitlines()
    assert lines[0].startswith("| axis | bias (mm) | RMS error (mm)")
    for axis, line in zip("xy", lines[2:4]):
        cells = [x.strip() for x in line.strip("|").split("|")]
        assert cells[0] == axis
        i = "xy".index(axis)
        want = [c.bias[i], c.rms[i], c.rms_about_mean[i], c.max_abs[i], c.median_sigma, c.sigma_honesty[i]]
        np.testing.assert_allclose([float(v) for v in cells[1:7]], want, rtol=1e-5)
        assert cells[7] == f"{c.fraction_valid:.6g} (34/36)"


def test_truth_against_itself_is_zero(tmp_path):
    sc = _scene()
    truth = write_ground_truth(sc, tmp_path / "truth.csv")
    c = compare_to_truth(truth, sc)
    assert np.all(c.rms == 0) and np.all(c.max_abs == 0) and c.fraction_valid == 1
    assert np.all(np.isnan(c.sigma_honesty))  # sigma 0: honesty undefined


def test_tracks_and_measure_result_agree_with_their_csv(tmp_path):
    # The three input types of a real (small, fast) measurement give the same comparison.
    from optivib.config import MeasureConfig
    from optivib.measure import measure_video

    sc = _scene(n=36)
    cfg = MeasureConfig().updated({"target": {"board": [3, 3]}, "scale": {"mm_per_px": SCALE},
                                   "input": {"fps_hz": sc.fps_hz}, "checkerboard": {"template_frames": 5}})
    res = measure_video(write_npy(sc, tmp_path / "rec.npy"), tmp_path / "out", cfg)
    truth = write_ground_truth(sc, tmp_path / "truth.csv", mm_per_px=SCALE)
    from_csv = compare_to_truth(res.files["targets"], truth, unit="mm")
    from_result = compare_to_truth(res, truth, unit="mm")
    np.testing.assert_allclose(from_result.rms, from_csv.rms, rtol=1e-4, atol=1e-9)  # CSV keeps 6 decimals
    from_tracks = compare_to_truth(res.tracks[0], sc)
    np.testing.assert_allclose(from_tracks.rms * SCALE, from_csv.rms, rtol=1e-3, atol=1e-6)
    with pytest.raises(OptivibError, match="no mm columns"):
        compare_to_truth(res.tracks[0], truth, unit="mm")


def test_errors(tmp_path, case):
    sc, frames, err, sigma, valid, meas, truth, b, a = case
    with pytest.raises(OptivibError, match="unit 'm'"):
        compare_to_truth(meas, truth, unit="m")
    with pytest.raises(OptivibError, match="quantity 'speed'"):
        compare_to_truth(meas, truth, quantity="speed")
    with pytest.raises(OptivibError, match="px only"):
        compare_to_truth(meas, truth, quantity="position", unit="mm")
    with pytest.raises(OptivibError, match="file not found"):
        compare_to_truth(tmp_path / "nope.csv", truth)
    short = write_ground_truth(_scene(n=20), tmp_path / "short.csv")
    with pytest.raises(OptivibError, match=r"no row for measured frame\(s\) 20-38"):
        compare_to_truth(meas, short)
    two = _write_measured(tmp_path / "two.csv", sc, frames[:3], err[:3], sigma[:3], valid[:3],
                          extra_rows=["5,0.25,other,1,1,0,0,0.1,1,ok,0,0,0.25"])
    with pytest.raises(OptivibError, match="choose one"):
        compare_to_truth(two, truth)
    assert compare_to_truth(two, truth, target="marker").n_frames == 3
    with pytest.raises(OptivibError, match="no target 'boom'"):
        compare_to_truth(two, truth, target="boom")
    no_mm = _write_measured(tmp_path / "nomm.csv", sc, frames, err, sigma, valid, with_mm=False)
    with pytest.raises(OptivibError, match="measured: no mm columns"):
        compare_to_truth(no_mm, truth, unit="mm")
    with pytest.raises(OptivibError, match="truth: no mm columns"):
        compare_to_truth(meas, sc, unit="mm")
    (tmp_path / "bad.csv").write_text("frame,t_s\n0,0\n")
    with pytest.raises(OptivibError, match="no column x_px"):
        compare_to_truth(tmp_path / "bad.csv", truth)
    with pytest.raises(OptivibError, match="expected a targets.csv path"):
        compare_to_truth(42, truth)
