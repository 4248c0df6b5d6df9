"""Tests of ``optivib calibrate`` through ``optivib.cli.main.main`` (the console-script entry point).

``main()`` is what turns an OptivibError into the one-line ``optivib calibrate: error: ...``
message with exit status 1, so bad-input tests call it and check status, stderr and the output
folder.  The calibration numbers themselves are tested in tests/calib/test_zhang.py.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

import optivib.calib
from optivib.calib import CameraModel, calibrate_camera
from optivib.cli.main import main
from optivib.cli.options import check_output_file, expand_images, natural_key
from optivib import OptivibError

DATA = Path(__file__).resolve().parents[1] / "data"
OPENCV_DIR = DATA / "opencv-stereo-chessboard"
LADISK_DIR = DATA / "ladisk-mssp-calibration-6x4"
LEFT = sorted(OPENCV_DIR.glob("left[0-9][0-9].jpg"))
#: the settings that reproduce OpenCV's left_intrinsics.yml (see tests/data/opencv-stereo-chessboard/SOURCE.md)
OPENCV_ARGS = ["--board", "9x6", "--square", "25", "--fix-aspect-ratio", "--subpix-window", "11"]


def run(capsys, *args) -> tuple[int, str, str]:
    rc = main(["calibrate", *map(str, args)])
    out, err = capsys.readouterr()
    return rc, out, err


def assert_one_line_error(rc: int, err: str, *fragments: str) -> None:
    assert rc == 1, err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("optivib calibrate: error: "), err
    assert "Traceback" not in err
    for f in fragments:
        assert f in lines[0], (f, lines[0])


def listing(folder: Path) -> list[str]:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.fixture()
def left_dir(tmp_path) -> Path:
    d = tmp_path / "views"
    d.mkdir()
    for f in LEFT:
        shutil.copy(f, d / f.name)
    return d


# -- the happy path --------------------------------------------------------------------

def test_calibrate_folder_writes_yaml_plot_and_summary(capsys, left_dir, tmp_path):
    out_dir = tmp_path / "out" / "cal"  # created, as every command creates its output folder (issue 16)
    rc, out, err = run(capsys, left_dir, *OPENCV_ARGS, "-o", out_dir / "camera.yaml")
    assert rc == 0, err
    assert err == ""  # no warnings, and no progress bar when stderr is not a terminal
    assert listing(out_dir) == ["camera.yaml", "camera_per_view_errors.png"]

    lib = calibrate_camera(sorted(left_dir.iterdir()), (9, 6), 25.0, fix_aspect_ratio=True, subpix_window_px=11)
    cam = CameraModel.from_yaml(out_dir / "camera.yaml")
    np.testing.assert_array_equal(cam.camera_matrix, lib.camera.camera_matrix)
    np.testing.assert_array_equal(cam.per_view_rms_px, lib.camera.per_view_rms_px)
    assert cam.view_names == tuple(str(left_dir / f.name) for f in LEFT)
    assert cam.flags == cv2.CALIB_FIX_ASPECT_RATIO and cam.board_size == (9, 6) and cam.square_size_mm == 25.0
    assert cam.subpix_window_px == 11  # every setting the result depends on is in the file (issue 16)

    assert "13 views used, 0 skipped" in out
    assert f"RMS reprojection error {lib.camera.rms_px:.4f} px" in out
    for name in ("fx", "fy", "cx", "cy"):
        assert f"{name} = {getattr(lib.camera, name):10.3f} +/- {lib.camera.std(name):.3f} px" in out
    assert str(out_dir / "camera_per_view_errors.png") in out

    png = (out_dir / "camera_per_view_errors.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000


def test_glob_pattern_plot_option_and_options_reach_the_library(capsys, left_dir, tmp_path, monkeypatch):
    seen = {}
    real = optivib.calib.calibrate_camera

    def spy(images, board_size, square_size_mm, **kw):
        seen.update(images=list(images), board_size=board_size, square=square_size_mm, **kw)
        return real(images, board_size, square_size_mm, **kw)

    monkeypatch.setattr(optivib.calib, "calibrate_camera", spy)
    plot = tmp_path / "chart.svg"
    rc, out, err = run(capsys, str(left_dir / "left0*.jpg"), "--board", "9x6", "--square", "24.5", "--zero-tangent",
                       "--radial", "2", "--subpix-window", "7", "--plot", plot, "-o", tmp_path / "c.yml")
    assert rc == 0, err
    assert [p.name for p in seen["images"]] == [f"left0{i}.jpg" for i in range(1, 10)]
    assert seen["board_size"] == (9, 6) and seen["square"] == 24.5
    assert seen["zero_tangent_dist"] is True and seen["n_radial"] == 2 and seen["fix_aspect_ratio"] is False
    assert seen["subpix_window_px"] == 7
    assert "9 views used" in out
    assert plot.read_text().lstrip().startswith("<?xml") and "<svg" in plot.read_text()
    cam = CameraModel.from_yaml(tmp_path / "c.yml")
    assert cam.flags == cv2.CALIB_ZERO_TANGENT_DIST | cv2.CALIB_FIX_K3
    assert cam.dist_coeffs[2] == cam.dist_coeffs[3] == cam.dist_coeffs[4] == 0.0


def test_views_without_board_are_reported(capsys, left_dir, tmp_path):
    cv2.imwrite(str(left_dir / "left15_blank.png"), np.full((480, 640), 128, np.uint8))
    rc, out, err = run(capsys, left_dir, *OPENCV_ARGS, "-o", tmp_path / "camera.yaml")
    assert rc == 0, err
    assert "13 views used, 1 skipped" in out and "skipped (board not found): " in out and "left15_blank.png" in out
    assert "WARNING" in err and "left15_blank.png" in err and len(err.strip().splitlines()) == 1
    assert CameraModel.from_yaml(tmp_path / "camera.yaml").skipped_views == (str(left_dir / "left15_blank.png"),)
    # -q keeps the warning, -qq silences it
    rc = main(["-q", "calibrate", str(left_dir), *OPENCV_ARGS, "-o", str(tmp_path / "camera.yaml")])
    out, err = capsys.readouterr()
    assert rc == 0 and "left15_blank.png" in err and len(err.strip().splitlines()) == 1
    rc = main(["-qq", "calibrate", str(left_dir), *OPENCV_ARGS, "-o", str(tmp_path / "camera.yaml")])
    out, err = capsys.readouterr()
    assert rc == 0 and err == ""


# -- bad input: one line on stderr, status 1, nothing written ---------------------------

def test_missing_image(capsys, tmp_path):
    rc, out, err = run(capsys, LEFT[0], tmp_path / "missing.jpg", LEFT[1], *OPENCV_ARGS, "-o", tmp_path / "c.yaml")
    assert_one_line_error(rc, err, "missing.jpg", "not found")
    assert listing(tmp_path) == []


def test_mixed_image_sizes(capsys, tmp_path):
    odd = sorted(LADISK_DIR.glob("*.jpg"))[0]
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    rc, out, err = run(capsys, LEFT[0], LEFT[1], odd, LEFT[2], *OPENCV_ARGS, "-o", out_dir / "c.yaml")
    assert_one_line_error(rc, err, odd.name, "768x768", "640x480", "left01.jpg")
    assert listing(out_dir) == []


def test_wrong_board_size(capsys, tmp_path):
    # 10x7 counts squares instead of inner corners: no view is found
    rc, out, err = run(capsys, *LEFT[:4], "--board", "10x7", "--square", "25", "-o", tmp_path / "c.yaml")
    assert_one_line_error(rc, err, "10x7", "found in only 0 of 4 images", "at least 3")
    assert listing(tmp_path) == []


@pytest.mark.parametrize("case", ["parent_is_file", "ancestor_is_file", "output_is_folder"])
def test_unwritable_output_fails_before_calibrating(capsys, tmp_path, monkeypatch, case):
    def boom(*a, **k):  # the check must come before the expensive work
        raise AssertionError("calibrate_camera called")

    monkeypatch.setattr(optivib.calib, "calibrate_camera", boom)
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "a_folder").mkdir()
    target = {"parent_is_file": tmp_path / "a_file" / "c.yaml",
              "ancestor_is_file": tmp_path / "a_file" / "such" / "c.yaml",
              "output_is_folder": tmp_path / "a_folder"}[case]
    before = listing(tmp_path)
    rc, out, err = run(capsys, *LEFT[:3], *OPENCV_ARGS, "-o", target)
    assert_one_line_error(rc, err, "-o", str(target))
    assert listing(tmp_path) == before


@pytest.mark.skipif(os.name != "posix", reason="POSIX permissions")
def test_read_only_output_folder(capsys, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):
            pytest.skip("running as a user that ignores permissions (root)")
        rc, out, err = run(capsys, *LEFT[:3], *OPENCV_ARGS, "-o", ro / "c.yaml")
        assert_one_line_error(rc, err, "not writable", str(ro))
        assert listing(ro) == []
    finally:
        ro.chmod(0o700)


def test_unwritable_plot_path(capsys, tmp_path):
    (tmp_path / "x").write_text("")
    rc, out, err = run(capsys, *LEFT[:3], *OPENCV_ARGS, "-o", tmp_path / "c.yaml", "--plot", tmp_path / "x" / "p.png")
    assert_one_line_error(rc, err, "--plot", "cannot create output folder")
    rc, out, err = run(capsys, *LEFT[:3], *OPENCV_ARGS, "-o", tmp_path / "c.yaml", "--plot", tmp_path / "p.docx")
    assert_one_line_error(rc, err, "--plot", "unsupported figure format")
    assert listing(tmp_path) == ["x"]


@pytest.mark.parametrize("args, fragment", [
    (["--board", "9by6", "--square", "25"], "--board '9by6'"),
    (["--board", "9x6", "--square", "-2"], "--square -2"),
    (["--board", "9x6", "--square", "25", "--radial", "9"], "--radial 9: expected an integer 0..6"),
    (["--board", "9x6", "--square", "25", "--subpix-window", "0"], "--subpix-window 0"),
])
def test_bad_options(capsys, tmp_path, args, fragment):
    rc, out, err = run(capsys, *LEFT[:3], *args, "-o", tmp_path / "c.yaml")
    assert_one_line_error(rc, err, fragment)
    assert listing(tmp_path) == []


def test_bad_output_suffix_and_empty_pattern(capsys, tmp_path):
    rc, out, err = run(capsys, *LEFT[:3], *OPENCV_ARGS, "-o", tmp_path / "camera.txt")
    assert_one_line_error(rc, err, "camera.txt", ".yaml")
    rc, out, err = run(capsys, str(tmp_path / "*.png"), *OPENCV_ARGS, "-o", tmp_path / "c.yaml")
    assert_one_line_error(rc, err, "*.png", "no files match")
    (tmp_path / "empty").mkdir()
    rc, out, err = run(capsys, tmp_path / "empty", *OPENCV_ARGS, "-o", tmp_path / "c.yaml")
    assert_one_line_error(rc, err, "empty", "no image files")
    assert listing(tmp_path) == ["empty"]


# -- the argument helpers -------------------------------------------------------------

def test_expand_images_natural_order_and_dedup(tmp_path):
    files = expand_images([LADISK_DIR])
    stems = [p.stem.rsplit("jpeg", 1)[1] for p in files]
    assert stems[:4] == ["5", "6", "9", "10"] and stems[-1] == "53" and len(files) == 29
    assert all(p.suffix == ".jpg" for p in files)  # SOURCE.md is not an image
    again = expand_images([LEFT[2], str(OPENCV_DIR / "left0[1-3].jpg"), OPENCV_DIR])
    assert [p.name for p in again][:3] == ["left03.jpg", "left01.jpg", "left02.jpg"]
    assert len(again) == 13  # each file once, first mention wins
    with pytest.raises(OptivibError, match="no images given"):
        expand_images([])
    assert sorted(["b10", "b9", "a"], key=natural_key) == ["a", "b9", "b10"]


def test_check_output_file(tmp_path):
    assert check_output_file(tmp_path / "c.yaml") == tmp_path / "c.yaml"
    assert listing(tmp_path) == []  # the write probe is removed
    assert check_output_file(tmp_path / "new" / "sub" / "c.yaml") == tmp_path / "new" / "sub" / "c.yaml"
    assert listing(tmp_path) == []  # checked, not created: a command that fails leaves no empty folder
    (tmp_path / "f").write_text("")
    with pytest.raises(OptivibError, match=r"^-o .*: cannot create output folder \(.*f is not a folder\)$"):
        check_output_file(tmp_path / "f" / "c.yaml")
