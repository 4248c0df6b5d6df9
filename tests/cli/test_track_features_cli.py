"""``optivib track --target features|points`` end to end on a rendered speckle scene."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from optivib.cli.main import main
from optivib.synth import Scene, write_npy

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "track"))
from test_features import SpeckleTarget, speckle, wobble  # noqa: E402

FPS = 60.0


@pytest.fixture(scope="module")
def scene():
    a = SpeckleTarget((45, 55), (60, 60), seed=11, trajectory=wobble(1.0, 3.0, 0.7, 3.0, bias=(0, 0)), name="a")
    b = SpeckleTarget((135, 55), (60, 60), seed=12, trajectory=wobble(0.5, 7.3, 0.8, 5.1, phase=1.1, bias=(0, 0)),
                      name="b")
    bg = speckle((90, 55), (180, 110), 500, 13)
    return Scene((110, 180), (a, b), n_frames=40, fps_hz=FPS, blur_sigma_px=1.0, noise_sigma=2.0,
                 background_rects=tuple(bg), seed=9)


@pytest.fixture(scope="module")
def stack(scene, tmp_path_factory):
    return write_npy(scene, tmp_path_factory.mktemp("v") / "clip.npy")


def _run(args, capsys):
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def _read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_features_grouped_relative_to_static_in_mm(scene, stack, tmp_path, capsys):
    out = tmp_path / "o"
    code, _, err = _run(["-q", "track", str(stack), "--fps", str(FPS), "--target", "features", "--max-points", "80",
                         "--min-distance", "9", "--reference", "static", "--scale", "0.5", "-o", str(out)], capsys)
    assert code == 0, err
    run = json.loads((out / "run.json").read_text())
    names = [t["name"] for t in run["targets"]]
    assert names[:2] == ["g1", "g2"] and "static" in names
    assert run["tracker"]["method"] == "features" and run["references"] == ["static"]
    assert run["targets"][0]["compensated_by"] == ["static"] and run["targets"][0]["n_points"] >= 5
    rows = _read(out / "targets.csv")
    for name, k in (("g1", 0), ("g2", 1)):
        tr = [r for r in rows if r["target"] == name]
        assert len(tr) == scene.n_frames and all(r["valid"] == "1" for r in tr)
        dx_mm = np.array([[float(r["dx_mm"]), float(r["dy_mm"])] for r in tr])
        truth = scene.targets[k].trajectory(scene.t_s)
        err = dx_mm - 0.5 * (truth - truth[:1])
        err -= err.mean(axis=0)  # the datum (the reference frame's own noise)
        assert np.sqrt(np.mean(err ** 2)) < 0.5 * 0.02
    pts = _read(out / "points.csv")
    assert len(pts) == scene.n_frames * run["tracker"]["n_points_total"]


def test_points_at(scene, stack, tmp_path, capsys):
    out = tmp_path / "p"
    code, stdout, err = _run(["track", str(stack), "--target", "points", "--at", "36,60;141.5,51", "--window", "15",
                              "-o", str(out)], capsys)
    assert code == 0, err
    assert "valid: p1 40, p2 40" in stdout
    rows = _read(out / "targets.csv")
    for name, k in (("p1", 0), ("p2", 1)):
        d = np.array([[float(r["dx_px"]), float(r["dy_px"])] for r in rows if r["target"] == name])
        truth = scene.targets[k].trajectory(scene.t_s)
        assert np.abs(d - (truth - truth[:1])).max() < 0.08
    run = json.loads((out / "run.json").read_text())
    assert run["tracker"]["window_px"] == 15 and run["targets"][1]["ref_xy_px"] == [141.5, 51.0]


@pytest.mark.parametrize("args, message", [
    (["--target", "points"], "--target points needs --at"),
    (["--target", "features", "--at", "30,40"], "--at gives points for --target points"),
    (["--target", "points", "--at", "30;40"], "--at '30;40': expected X,Y"),
    (["--target", "features", "--window", "20"], "--window 20: expected an odd"),
    (["--target", "features", "--board", "3x3"], "--board/--square describe a checkerboard"),
    (["--target", "features", "--name", "x"], "--name: grouped features"),
])
def test_bad_input_one_line_error(stack, tmp_path, capsys, args, message):
    out = tmp_path / "bad"
    # -qq: errors only (the .npy stack has no frame rate: a warning under -q)
    code, _, err = _run(["-qq", "track", str(stack), *args, "-o", str(out)], capsys)
    assert code == 1, err
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (out / "targets.csv").exists() and not (out / "run.json").exists()


def test_flat_video_and_flat_roi(tmp_path, capsys):
    tex = SpeckleTarget((25, 30), (40, 50), seed=2)
    flat = write_npy(Scene((60, 100), (tex,), n_frames=3, noise_sigma=2.0), tmp_path / "flat.npy")
    code, _, err = _run(["-qq", "track", str(flat), "--target", "features", "--roi", "60,10,35,45",
                         "-o", str(tmp_path / "o")], capsys)  # -qq: errors only (a .npy has no frame rate)
    assert code == 1 and "no trackable features inside --roi 60,10,35,45" in err
    assert len(err.strip().splitlines()) == 1
    code, _, err = _run(["-q", "track", str(flat), "--target", "features", "--roi", "5,5,40,50",
                         "-o", str(tmp_path / "o2")], capsys)
    assert code == 0, err
    assert {r["target"] for r in _read(tmp_path / "o2" / "targets.csv")} == {"roi1"}
