"""``optivib track`` end to end on real video files, and its handling of bad input."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from optivib.cli.main import main
from optivib.synth import CheckerboardTarget, Scene, sinusoid, write_ground_truth, write_video

FPS = 50.0
SCALE = 2.5  # mm/px


@pytest.fixture(scope="module")
def scene():
    return Scene((160, 200), (CheckerboardTarget((100.4, 80.3), square_px=20.0,
                                                 trajectory=sinusoid((0.6, 0.4), (2.5, 4.1))),),
                 n_frames=100, fps_hz=FPS, noise_sigma=2.0, blur_sigma_px=0.8, seed=11)


@pytest.fixture(scope="module")
def video(scene, tmp_path_factory):
    d = tmp_path_factory.mktemp("video")
    path = write_video(scene, d / "clip.mkv", codec="ffv1", pix_fmt="gray")
    return Path(path)


def _read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _run(args, capsys):
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_track_writes_schema_and_matches_truth(scene, video, tmp_path, capsys):
    out = tmp_path / "out"
    code, stdout, err = _run(["-q", "track", str(video), "--board", "3x3", "--scale", str(SCALE), "-o", str(out)],
                             capsys)
    assert code == 0, err
    rows = _read(out / "targets.csv")
    assert list(rows[0].keys())[:10] == ["frame", "t_s", "target", "x_px", "y_px", "dx_px", "dy_px", "sigma_px",
                                         "valid", "reason"]
    assert {"dx_mm", "dy_mm", "sigma_mm"} <= set(rows[0])
    assert len(rows) == scene.n_frames
    t = np.array([float(r["t_s"]) for r in rows])
    np.testing.assert_allclose(t, np.arange(scene.n_frames) / FPS, atol=1e-6)  # container timestamps
    dx_mm = np.array([[float(r["dx_mm"]), float(r["dy_mm"])] for r in rows])
    sig_mm = np.array([float(r["sigma_mm"]) for r in rows])
    truth = write_ground_truth(scene, tmp_path / "truth.csv", mm_per_px=SCALE)
    tr = _read(truth)
    true_mm = np.array([[float(r["dx_mm"]), float(r["dy_mm"])] for r in tr])
    err_mm = dx_mm - true_mm
    err_mm -= err_mm.mean(axis=0)  # datum offset: the reference template's own error
    # lossless video: the errors are the tracker's, honest sigma -> within 5 sigma everywhere
    assert np.all(np.abs(err_mm) < 5 * sig_mm[:, None])
    pts = _read(out / "points.csv")
    assert len(pts) == 9 * scene.n_frames
    assert list(pts[0].keys())[:11] == ["frame", "t_s", "target", "point", "x_px", "y_px", "dx_px", "dy_px",
                                        "sigma_px", "valid", "reason"]
    run = json.loads((out / "run.json").read_text())
    assert run["complete"] is True and run["frames"]["tracked"] == scene.n_frames
    assert run["input"]["fps_source"] == "container" and abs(run["input"]["fps_hz"] - FPS) < 1e-6
    assert run["geometry"]["mode"] == "scale" and run["versions"]["optivib"]
    assert not list(out.glob("*.part")) and not list(out.glob(".*"))  # no temporary files left


def test_fps_override_and_frame_range(video, tmp_path, capsys):
    out = tmp_path / "o"
    code, _, err = _run(["-q", "track", str(video), "--board", "3x3", "--fps", "600", "--start", "10",
                         "--stop", "60", "-o", str(out)], capsys)
    assert code == 0, err
    rows = _read(out / "targets.csv")
    assert [int(r["frame"]) for r in rows] == list(range(10, 60))
    np.testing.assert_allclose([float(r["t_s"]) for r in rows], np.arange(10, 60) / 600.0, atol=1e-9)
    assert "dx_mm" not in rows[0]


def test_progress_bar_and_quiet(video, tmp_path, capsys, monkeypatch):
    from optivib.cli import _progress

    calls = []
    orig = _progress.ProgressBar.__call__

    def spy(self, done, total=None):
        calls.append((done, total, self.enabled))
        return orig(self, done, total)

    monkeypatch.setattr(_progress.ProgressBar, "__call__", spy)
    code, _, _ = _run(["track", str(video), "--board", "3x3", "--stop", "40", "-o", str(tmp_path / "p")], capsys)
    assert code == 0 and calls and calls[-1][0] == 40
    calls.clear()
    code, stdout, err = _run(["-q", "track", str(video), "--board", "3x3", "--stop", "40", "-o",
                              str(tmp_path / "q")], capsys)
    assert code == 0 and stdout == "" and err == ""
    assert calls and not any(enabled for _, _, enabled in calls)


def _one_line_error(code, err, *needles):
    assert code not in (0, None)
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for n in needles:
        assert n in lines[0], lines[0]


@pytest.mark.parametrize("case", ["missing", "garbage", "empty_npy", "no_marker", "wrong_board", "roi_outside",
                                  "bad_roi_text", "bad_board_text", "camera_missing"])
def test_bad_input_is_one_line_error_and_no_output(case, video, tmp_path, capsys):
    out = tmp_path / "out"
    args = ["track", str(video), "--board", "3x3", "-o", str(out)]
    needle = []
    if case == "missing":
        args[1] = str(tmp_path / "nope.mp4")
        needle = ["nope.mp4"]
    elif case == "garbage":
        bad = tmp_path / "bad.mp4"
        bad.write_bytes(b"this is not a video" * 100)
        args[1] = str(bad)
        needle = ["bad.mp4"]
    elif case == "empty_npy":
        p = tmp_path / "empty.npy"
        np.save(p, np.zeros((0, 40, 40), np.uint8))
        args[1:2] = [str(p), "--fps", "10"]
        needle = ["empty.npy"]
    elif case == "no_marker":
        p = tmp_path / "flat.npy"
        np.save(p, np.full((5, 60, 60), 100, np.uint8))
        args[1:2] = [str(p), "--fps", "10"]
        needle = ["no checkerboard"]
    elif case == "wrong_board":
        args[args.index("3x3")] = "5x4"
        needle = ["5x4"]
    elif case == "roi_outside":
        args += ["--roi", "150,100,200,200"]
        needle = ["--roi"]
    elif case == "bad_roi_text":
        args += ["--roi", "1,2,3"]
        needle = ["--roi"]
    elif case == "bad_board_text":
        args[args.index("3x3")] = "three"
        needle = ["--board"]
    elif case == "camera_missing":
        args += ["--camera", str(tmp_path / "cam.yaml"), "--square", "20"]
        needle = ["cam.yaml"]
    code, _, err = _run(args, capsys)
    _one_line_error(code, err, *needle)
    assert not out.exists()  # not even an empty folder (issue 16)


def test_unwritable_output_folder(video, tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    code, _, err = _run(["track", str(video), "--board", "3x3", "-o", str(blocker / "sub")], capsys)
    _one_line_error(code, err, "sub")


def test_truncated_video_keeps_frames_and_says_so(scene, tmp_path, capsys):
    # Matroska, like a recording cut off while writing: readable up to where it stops
    full = write_video(scene, tmp_path / "clip.mkv", codec="libx264", crf=0)
    data = Path(full).read_bytes()
    cut = tmp_path / "cut.mkv"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    out = tmp_path / "out"
    code, _, err = _run(["-q", "track", str(cut), "--board", "3x3", "-o", str(out)], capsys)
    assert code == 4, err  # not success: the outputs are incomplete (2 is a usage error)
    assert "warning" in err and "complete=false" in err
    run = json.loads((out / "run.json").read_text())
    assert run["complete"] is False and run["input"]["truncated"] is True
    rows = _read(out / "targets.csv")
    assert 0 < len(rows) < scene.n_frames


def test_lossy_video_is_flagged(scene, video, tmp_path, capsys):
    lossy = write_video(scene, tmp_path / "lossy.mp4", codec="libx264", crf=18, preset="ultrafast")
    code, _, err = _run(["track", str(lossy), "--board", "3x3", "--stop", "40", "-o", str(tmp_path / "a")], capsys)
    assert code == 0
    assert "lossy" in err and "sigma covers image noise only" in err
    run = json.loads((tmp_path / "a" / "run.json").read_text())
    assert run["input"]["codec"] == "h264" and run["input"]["lossy"] is True
    # -q keeps the warning (it hides progress and summary lines), -qq hides it
    code, out, err = _run(["-q", "track", str(lossy), "--board", "3x3", "--stop", "40", "-o", str(tmp_path / "q")],
                          capsys)
    assert code == 0 and out == "" and "lossy" in err
    code, out, err = _run(["-qq", "track", str(lossy), "--board", "3x3", "--stop", "40", "-o", str(tmp_path / "qq")],
                          capsys)
    assert code == 0 and out == "" and err == ""
    code, _, err = _run(["track", str(video), "--board", "3x3", "--stop", "40", "-o", str(tmp_path / "b")], capsys)
    assert code == 0 and "lossy" not in err
    assert json.loads((tmp_path / "b" / "run.json").read_text())["input"]["lossy"] is False


def test_camera_and_extrinsics_columns(tmp_path, capsys):
    """--camera + --square (PnP mode) and --extrinsics through the CLI, against the fronto-parallel truth."""
    from optivib.calib import CameraModel

    f_px, z_m, square_mm = 1200.0, 3.0, 50.0  # 20 px squares
    sc = Scene((160, 200), (CheckerboardTarget((100.0, 80.0), square_px=f_px * square_mm / 1000.0 / z_m,
                                               trajectory=sinusoid((0.6, 0.4), (2.5, 4.1))),),
               n_frames=60, fps_hz=FPS, noise_sigma=2.0, blur_sigma_px=0.8, seed=12)
    vid = write_video(sc, tmp_path / "v.mkv", codec="ffv1", pix_fmt="gray")
    CameraModel(np.array([[f_px, 0, 100.0], [0, f_px, 80.0], [0, 0, 1]]), np.zeros(5), (160, 200)).to_yaml(
        tmp_path / "camera.yaml")
    (tmp_path / "frame.yaml").write_text("world_frame: boom\nR_world_cam: [[0,0,1],[-1,0,0],[0,-1,0]]\n"
                                         "t_world_cam_mm: [0, 0, 1000]\n")
    out = tmp_path / "out"
    code, _, err = _run(["-q", "track", str(vid), "--board", "3x3", "--square", str(square_mm), "--camera",
                         str(tmp_path / "camera.yaml"), "--extrinsics", str(tmp_path / "frame.yaml"), "-o", str(out)],
                        capsys)
    assert code == 0, err
    rows = _read(out / "targets.csv")
    for col in ("dx_mm", "dx_cam_mm", "dz_cam_mm", "X_mm", "Z_mm", "dY_mm", "sigma_X_mm"):
        assert col in rows[0], col
    valid = np.array([r["valid"] == "1" for r in rows])
    assert valid.mean() > 0.95
    dx = np.array([float(r["dx_mm"]) for r in rows])[valid]
    truth = (sc.target_xy_px()[:, 0] - sc.target_xy_px()[0, 0])[valid] * z_m / f_px * 1000.0
    sig = np.array([float(r["sigma_mm"]) for r in rows])[valid]
    err_mm = dx - truth - np.mean(dx - truth)
    assert np.all(np.abs(err_mm) < 5 * sig)  # honest sigma: every error within 5 sigma
    X = np.array([float(r["X_mm"]) for r in rows])[valid]
    np.testing.assert_allclose(X, z_m * 1000.0, rtol=5e-3)  # the camera looks along world +X, 3 m away
    run = json.loads((out / "run.json").read_text())
    assert run["geometry"]["mode"] == "pnp" and run["geometry"]["world_frame"] == "boom"


def test_exit_statuses_are_distinct(video, tmp_path, capsys):
    """2 is click's usage error, 4 an incomplete result (above), 1 bad input: a script can tell them apart."""
    code, _, err = _run(["track", str(video), "--board", "3x3", "--no-such-option", "-o", str(tmp_path / "o")],
                        capsys)
    assert code == 2 and "No such option" in err and not (tmp_path / "o").exists()
    code, _, err = _run(["track", str(tmp_path / "missing.mp4"), "--board", "3x3", "-o", str(tmp_path / "o")],
                        capsys)
    assert code == 1
