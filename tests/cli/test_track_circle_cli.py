"""``optivib track --target circle`` end to end: several targets, a reference, angular conversion, bad input."""

from __future__ import annotations

import csv
import json
import math

import numpy as np
import pytest

from optivib.cli.main import main
from optivib.synth import CircleTarget, Scene, sinusoid, write_npy

FPS = 10.0
ALPHA = 1.963  # arcsec/px
DIST = 31.4  # m
ARCSEC = math.pi / (180 * 3600)


@pytest.fixture(scope="module")
def scene():
    shake = sinusoid((2.0, 1.5), (0.31, 0.23))  # the instrument wobbles by 2 px
    vib = sinusoid((0.4, 0.6), (1.8, 2.3))
    tgs = (CircleTarget((50.3, 45.6), 20.0, 50.0, 200.0, 46.0, trajectory=vib, name="tip"),
           CircleTarget((130.2, 44.9), 16.0, 50.0, 200.0, 40.0, name="ground"))
    return Scene((90, 180), tgs, n_frames=50, fps_hz=FPS, background=200.0, blur_sigma_px=0.8, noise_sigma=2.0,
                 camera_shake=shake, seed=21), vib


@pytest.fixture(scope="module")
def stack(scene, tmp_path_factory):
    sc, _ = scene
    return write_npy(sc, tmp_path_factory.mktemp("v") / "clip.npy")


def _read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _run(args, capsys):
    code = main(args)
    out, err = capsys.readouterr()
    return code, out, err


def test_two_circles_with_reference_in_mm(scene, stack, tmp_path, capsys):
    sc, vib = scene
    out = tmp_path / "o"
    code, stdout, err = _run(["-q", "track", str(stack), "--fps", str(FPS), "--target", "circle", "--name", "tip",
                              "--name", "ground", "--reference", "ground", "--distance", str(DIST),
                              "--angular-resolution", str(ALPHA), "-o", str(out)], capsys)
    assert code == 0, err
    rows = _read(out / "targets.csv")
    assert {r["target"] for r in rows} == {"tip", "ground"}
    assert {"a_px", "b_px", "sigma_x_px", "dx_mm", "sigma_mm"} <= set(rows[0])
    tip = [r for r in rows if r["target"] == "tip"]
    assert all(r["valid"] == "1" for r in tip)
    dx_mm = np.array([[float(r["dx_mm"]), float(r["dy_mm"])] for r in tip])
    sig_mm = np.array([float(r["sigma_mm"]) for r in tip])
    true_px = vib(sc.t_s) - vib(sc.t_s[:1])
    true_mm = DIST * np.tan(true_px * ALPHA * ARCSEC) * 1000.0
    err = dx_mm - true_mm
    err -= err.mean(axis=0)  # the datum (first frame's centres)
    assert np.all(np.abs(err) < 5 * sig_mm[:, None])  # shake removed to within the propagated noise
    assert np.sqrt(np.mean(err ** 2)) < 0.01  # ~0.3 px of shake would be 0.09 mm: far outside
    pts = _read(out / "points.csv")
    assert len(pts) == 2 * sc.n_frames
    run = json.loads((out / "run.json").read_text())
    assert run["references"] == ["ground"] and [t["name"] for t in run["targets"]] == ["tip", "ground"]
    assert run["targets"][0]["compensated_by"] == ["ground"] and run["targets"][1]["role"] == "reference"
    assert run["geometry"]["mode"] == "angular" and run["tracker"]["method"] == "circle"
    assert abs(run["targets"][0]["diameter_px"] - 20.0) < 0.3


def test_pixel_edges_and_roi(scene, stack, tmp_path, capsys):
    out = tmp_path / "p"
    code, _, err = _run(["-q", "track", str(stack), "--target", "circle", "--roi", "100,10,70,70",
                         "--edges", "pixel", "--max-center-sigma", "0.5", "-o", str(out)], capsys)
    assert code == 0, err
    rows = _read(out / "targets.csv")
    assert {r["target"] for r in rows} == {"c1"} and len(rows) == scene[0].n_frames
    run = json.loads((out / "run.json").read_text())
    assert run["tracker"]["subpixel_edges"] is False


@pytest.mark.parametrize("args, message", [
    (["--target", "circle", "--circles", "3"], "2 circular targets found in frame 0, expected 3"),
    (["--target", "circle", "--board", "3x3"], "--board/--square describe a checkerboard"),
    (["--target", "circle", "--reference", "nope"], "--reference nope: no such target"),
    (["--target", "circle", "--camera", "cam.yaml", "--square", "5"], "--board/--square"),
    (["--target", "circle", "--threshold", "median"], "--threshold 'median'"),
    (["--target", "circle", "--min-diameter", "30", "--max-diameter", "20"], "below --min-diameter"),
    (["--target", "circle", "--min-diameter", "40"], "no circular target found"),
    (["--target", "circle", "--turn-threshold", "3"], "need --station"),
    (["--board", "3x3", "--reference", "x"], "--reference needs several targets"),
    (["--target", "checkerboard"], "--board COLSxROWS is required"),
])
def test_bad_input_one_line_error(stack, tmp_path, capsys, args, message):
    out = tmp_path / "bad"
    # -qq: errors only (the .npy stack has no frame rate: a warning under -q)
    code, _, err = _run(["-qq", "track", str(stack), *args, "-o", str(out)], capsys)
    assert code == 1, err
    assert message in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err
    assert not (out / "targets.csv").exists() and not (out / "run.json").exists()


def test_station_log_gives_distance_and_flags_the_turn(scene, stack, tmp_path, capsys):
    """A log recorded from the GeoCOM simulator: EDM distance for b = d tan(beta), turned epochs invalid."""
    pytest.importorskip("geocompy", reason="the totalstation extra (geocompy) is not installed")
    from optivib.totalstation import GeoComSimulator, SimScenario, connect, record_station

    arcsec = math.pi / (180 * 3600)
    turn_at = 3.0  # s: the video (50 frames at 10 fps) spans 0-4.9 s
    sc_sim = SimScenario(hz_rad=1.0, v_rad=1.5708, turn_at_s=turn_at, turn_hz_rad=10 * arcsec,
                         slope_distance_m=DIST, distance_noise_m=0.0005)
    log = tmp_path / "station.csv"
    with GeoComSimulator(sc_sim, seed=3) as sim, connect(sim.address, timeout_s=1.0) as st:
        record_station(st, log, duration_s=5.2, angle_rate_hz=10.0, distance_every_s=2.0)
    out = tmp_path / "st"
    code, _, err = _run(["-q", "track", str(stack), "--fps", str(FPS), "--target", "circle", "--name", "tip",
                         "--name", "ground", "--reference", "ground", "--angular-resolution", str(ALPHA),
                         "--station", str(log), "-o", str(out)], capsys)
    assert code == 0, err
    run = json.loads((out / "run.json").read_text())
    assert abs(run["geometry"]["distance_m"] - DIST) < 0.002  # the EDM's median (noise 0.5 mm)
    assert run["geometry"]["distance_source"] == "station"
    tip = [r for r in _read(out / "targets.csv") if r["target"] == "tip"]
    t = np.array([float(r["t_s"]) for r in tip])
    valid = np.array([r["valid"] == "1" for r in tip])
    reason = [r["reason"] for r in tip]
    # the log is timed on the host clock from its start, the video from its first frame: offset 0 here,
    # so frames from the turn on are invalid (one log sample period of slack either way)
    assert valid[t < turn_at - 0.15].all()
    assert not valid[t > turn_at + 0.15].any() and {reason[i] for i in np.flatnonzero(t > turn_at + 0.15)} == \
        {"instrument_moved"}
    assert run["station"]["frames_turned"] >= 15


def test_angular_resolution_from_the_calibration_yaml(stack, tmp_path, capsys):
    good = tmp_path / "angular.yaml"
    good.write_text(f"arcsec_per_px: {ALPHA}\nsigma_arcsec_per_px: 0.0002\n")
    out = tmp_path / "y"
    code, _, err = _run(["-q", "track", str(stack), "--target", "circle", "--distance", str(DIST),
                         "--angular-resolution", str(good), "-o", str(out)], capsys)
    assert code == 0, err
    assert json.loads((out / "run.json").read_text())["geometry"]["arcsec_per_px"] == ALPHA
    split = tmp_path / "split.yaml"
    split.write_text("arcsec_per_px: null\narcsec_per_px_hz: 1.96\narcsec_per_px_v: 2.0\n")
    code, _, err = _run(["-q", "track", str(stack), "--target", "circle", "--distance", str(DIST),
                         "--angular-resolution", str(split), "-o", str(tmp_path / "z")], capsys)
    assert code == 1 and "differ significantly" in err and len(err.strip().splitlines()) == 1
