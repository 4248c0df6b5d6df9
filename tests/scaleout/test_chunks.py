"""One recording split across the workers of a real LocalCluster: the serial run's numbers, frame by frame."""

from __future__ import annotations

import contextlib
import json
import os
import threading
import time
from fractions import Fraction

import numpy as np
import pytest

from optivib.config import MeasureConfig
from optivib.io import frame_index, open_video
from optivib.measure import measure_video
from optivib.scaleout import plan_chunks
from optivib.synth import CheckerboardTarget, Scene, sinusoid

from indexed_video import read_index, write_indexed_h264

CFG = MeasureConfig().updated({"target": {"board": "3x3"}, "scale": {"mm_per_px": 0.5}})
N = 300


def _scene(n=N):
    # several pixels of motion: every sub-pixel phase, the fast path and the full path both taken
    return Scene((144, 192), (CheckerboardTarget((96.4, 84.3), square_px=16.0,
                                                 trajectory=sinusoid((4.6, 2.4), (2.5, 4.1))),),
                 n_frames=n, fps_hz=50.0, noise_sigma=2.0, blur_sigma_px=0.8, seed=5)


@pytest.fixture(scope="module")
def video(tmp_path_factory):
    path = tmp_path_factory.mktemp("chunks") / "indexed.mp4"
    write_indexed_h264(_scene(), path)
    return path


@pytest.fixture(scope="module")
def serial(video, tmp_path_factory):
    return measure_video(str(video), tmp_path_factory.mktemp("serial"), CFG)


def _same(a, b):
    """The chunked run holds the serial run's numbers (<= 1e-9 px; in fact bit for bit), validity and reasons."""
    ta, tb = a.tracks[0], b.tracks[0]
    np.testing.assert_array_equal(ta.frame, tb.frame)
    np.testing.assert_array_equal(ta.t_s, tb.t_s)
    for name in ("target_dxy_px", "point_dxy_px", "target_cov_px2", "point_sigma_px"):
        x, y = getattr(ta, name), getattr(tb, name)
        np.testing.assert_array_equal(np.isnan(x), np.isnan(y))
        assert np.nanmax(np.abs(x - y)) <= 1e-9, name
    for name in ("target_valid", "target_reason", "point_valid", "point_reason"):
        np.testing.assert_array_equal(getattr(ta, name), getattr(tb, name), err_msg=name)
    assert json.dumps(ta.settings["pixel_locking"], default=str) == json.dumps(tb.settings["pixel_locking"], default=str)
    for f in ("points", "targets"):
        assert a.files[f].read_bytes() == b.files[f].read_bytes(), f


def test_seeking_yields_the_frames_of_a_pass_from_the_start(video):
    """Every frame read after a seek is the frame of that index (its stamped number, its pixels, its time),
    including starts on, just before and just after key frames of a stream with B-frames."""
    idx = frame_index(video)
    assert idx.n_frames == N and idx.key_frames[0] == 0 and np.all(np.diff(idx.key_frames) <= 25)
    ref = {f.index: (f.t_s, f.image) for f in open_video(video, stop=260)}
    assert [read_index(im) for _, im in ref.values()] == list(range(260))
    for start in (1, 24, 25, 26, 49, 50, 51, 137, 230):
        got = list(open_video(video, start=start, stop=start + 30, seek_index=idx))
        assert [f.index for f in got] == list(range(start, start + 30))
        assert [read_index(f.image) for f in got] == list(range(start, start + 30))
        for f in got:
            assert f.t_s == ref[f.index][0] and np.array_equal(f.image, ref[f.index][1])


def test_chunks_give_the_serial_run_frame_by_frame(client, video, serial, tmp_path):
    par = measure_video(str(video), tmp_path / "par", CFG, cluster=client)
    _same(serial, par)
    assert serial.tracks[0].frame.tolist() == list(range(N))  # no frame missing or repeated
    p = par.run_info["parallel"]
    assert p["mode"] == "chunks" and p["workers"] == 2 and len(p["chunks"]) >= 3 and p["repaired"] == []
    starts = [c[0] for c in p["chunks"]]
    assert starts[0] == 30  # after the 30 warm-up frames (template averaging), tracked here
    assert all(s - p["run_in_frames"] in set(frame_index(video).key_frames.tolist()) for s in starts[1:])
    assert json.loads((tmp_path / "par" / "run.json").read_text())["parallel"]["mode"] == "chunks"


def test_a_chunk_that_starts_while_the_marker_is_hidden_is_tracked_again(client, tmp_path):
    """The run-in of a chunk that starts during an occlusion cannot know how long the marker has been
    lost (the re-acquisition schedule counts the attempts): its state differs from the serial run's, and
    the chunk is tracked again from the previous chunk's end - the serial run's results all the same."""
    path = tmp_path / "hidden.mp4"
    n = 300
    start, stop = 3, n - 40  # (and a frame range: the warm-up from frame 3, the last chunk ends at stop)
    cut = plan_chunks(start + 30, stop, np.arange(0, n, 25), 8, 6).start[1]  # where the chunks will be cut
    write_indexed_h264(_scene(n), path, hidden=range(cut - 40, cut + 15))
    np.testing.assert_array_equal(frame_index(path).key_frames, np.arange(0, n, 25))
    cfg = CFG.updated({"input": {"start": start, "stop": stop}})
    a = measure_video(str(path), tmp_path / "serial", cfg)
    b = measure_video(str(path), tmp_path / "par", cfg, cluster=client)
    _same(a, b)
    assert a.tracks[0].frame.tolist() == list(range(start, stop))
    hidden = (a.tracks[0].frame >= cut - 40) & (a.tracks[0].frame < cut + 15)
    assert not a.tracks[0].target_valid[hidden].any() and a.tracks[0].target_valid[~hidden].mean() > 0.97
    assert b.run_info["parallel"]["repaired"] == [1]


def test_a_worker_that_dies_mid_chunk_has_its_chunk_retried(client, video, serial, tmp_path):
    out = {}

    def run():
        out["res"] = measure_video(str(video), tmp_path / "par", CFG, cluster=client)

    th = threading.Thread(target=run)
    th.start()
    victim = None
    t_end = time.monotonic() + 60
    while victim is None and time.monotonic() < t_end and th.is_alive():
        for addr, keys in client.processing().items():
            if any(str(k).startswith("optivib-chunk-") for k in keys):
                victim = addr
                break
        time.sleep(0.01)
    assert victim is not None, "no chunk was seen running"
    with contextlib.suppress(Exception):  # the worker dies before it can answer
        client.run(os._exit, 1, workers=[victim])
    th.join(120)
    assert not th.is_alive()
    _same(serial, out["res"])
    assert victim not in client.nthreads()  # the worker did die (its nanny started a new one)


def test_a_file_that_cannot_be_seeked_is_tracked_serially_with_a_warning(client, tmp_path, caplog):
    import av

    sc = _scene(n=120)
    path = tmp_path / "raw.h264"  # an elementary stream: no container, no time stamps
    h, w = sc.image_shape
    with av.open(str(path), "w", format="h264") as c:
        st = c.add_stream("libx264", rate=Fraction(50))
        st.width, st.height, st.pix_fmt = w, h, "yuv420p"
        st.options = {"preset": "veryfast", "crf": "18"}
        for k in range(sc.n_frames):
            f = av.VideoFrame.from_ndarray(np.concatenate([sc.render(k), np.full((h // 2, w), 128, np.uint8)]),
                                           format="yuv420p")
            f.pts = k
            f.time_base = Fraction(1, 50)
            for p in st.encode(f):
                c.mux(p)
        for p in st.encode():
            c.mux(p)
    a = measure_video(str(path), tmp_path / "serial", CFG)
    with caplog.at_level("WARNING", logger="optivib"):
        b = measure_video(str(path), tmp_path / "par", CFG, cluster=client)
    _same(a, b)
    p = b.run_info["parallel"]
    assert p["mode"] == "serial" and "no time stamp" in p["why"]
    assert any("tracking serially" in r.getMessage() for r in caplog.records)


def test_a_tracker_that_carries_state_runs_serially_and_says_why(client, video, tmp_path):
    cfg = MeasureConfig().updated({"target": {"type": "features"}, "input": {"stop": 100}})
    res = measure_video(str(video), tmp_path / "f", cfg, cluster=client)
    p = res.run_info["parallel"]
    assert p["mode"] == "serial" and "FeatureTracker" in p["why"]
    assert res.tracks[0].n_frames == 100
