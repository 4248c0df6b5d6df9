"""Fixtures of the monitoring tests: a rendered marker recording, as a file, frames, and its optivib track result."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
from _helpers import F_HZ, FPS, SCALE

from optivib.cli.main import main
from optivib.synth import CheckerboardTarget, Scene, sinusoid, write_video


@pytest.fixture(scope="module")
def scene():
    return Scene((240, 320), (CheckerboardTarget((160.3, 120.2), square_px=16.0,
                                                 trajectory=sinusoid((0.8, 0.5), F_HZ)),),
                 n_frames=200, fps_hz=FPS, noise_sigma=2.0, blur_sigma_px=0.8, seed=3)


@pytest.fixture(scope="module")
def data(scene, tmp_path_factory):
    d = tmp_path_factory.mktemp("monitor")
    video = Path(write_video(scene, d / "clip.mkv", codec="ffv1", pix_fmt="gray"))
    frames = np.stack([np.asarray(f.image) for f in scene.frames()]).astype(np.uint8)
    np.save(d / "frames.npy", frames)
    # the reference result: optivib track on the same file
    assert main(["-q", "track", str(video), "--board", "3x3", "--scale", str(SCALE), "-o", str(d / "track")]) == 0
    with open(d / "track" / "targets.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    track = {k: np.array([float(r[k]) for r in rows]) for k in ("frame", "dx_px", "dy_px", "sigma_px", "dy_mm")}
    return {"dir": d, "video": video, "npy": d / "frames.npy", "frames": frames, "track": track}
