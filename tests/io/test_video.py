"""Tests of the video input stage (optivib.io.open_video).

All videos are rendered here with PyAV into ``tmp_path``; nothing is downloaded.
Pixel checks use lossless codecs (FFV1, x264 with qp=0, PNG-in-MOV) so the
oracle is the exact array that was encoded.
"""

from __future__ import annotations

import logging
import threading
import time
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import optivib.io._video as video_mod
from optivib import OptivibError
from optivib.io import Frame, open_video

DATA = Path(__file__).resolve().parents[3] / "shared" / "data"
H, W = 36, 52  # deliberately not multiples of 16/32 so line_size padding is exercised


# ---------------------------------------------------------------------------
# helpers
# ---------------------------------------------------------------------------

def write_video(path, frames, *, codec="ffv1", pix_fmt="gray", in_format="gray", fps=25,
                pts=None, time_base=None, options=None, container_options=None):
    """Encode ``frames`` (arrays in ``in_format``) into ``path``; return ``path``."""
    with av.open(str(path), "w", options=container_options or {}) as c:
        s = c.add_stream(codec, rate=fps)
        s.width, s.height, s.pix_fmt = frames[0].shape[1], frames[0].shape[0], pix_fmt
        if in_format == "yuv420p":
            s.height = frames[0].shape[0] * 2 // 3
        if options:
            s.options = options
        if time_base is not None:
            s.time_base = time_base
            s.codec_context.time_base = time_base
        for i, arr in enumerate(frames):
            f = av.VideoFrame.from_ndarray(arr, format=in_format)
            if in_format != pix_fmt:
                f = f.reformat(format=pix_fmt)
            if pts is not None:
                f.pts, f.time_base = pts[i], time_base
            for p in s.encode(f):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return path


def noise_frames(n, seed, dtype=np.uint8, high=256, shape=(H, W)):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, high, shape, dtype=dtype) for _ in range(n)]


def yuv420p_frames(n, seed):
    """Random Y *and* random chroma: a BGR round trip would change Y by tens of levels."""
    rng = np.random.default_rng(seed)
    ys, arrays = [], []
    for _ in range(n):
        y = rng.integers(0, 256, (H, W), dtype=np.uint8)
        u = rng.integers(0, 256, (H // 2, W // 2), dtype=np.uint8)
        v = rng.integers(0, 256, (H // 2, W // 2), dtype=np.uint8)
        ys.append(y)
        arrays.append(np.concatenate([y, u.reshape(-1, W), v.reshape(-1, W)], axis=0))
    return ys, arrays


def prefetch_threads():
    return [t for t in threading.enumerate() if t.name == "optivib-prefetch" and t.is_alive()]


def wait_no_prefetch_threads(timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while prefetch_threads() and time.monotonic() < deadline:
        time.sleep(0.01)
    return not prefetch_threads()


@pytest.fixture(scope="module")
def gray_mkv(tmp_path_factory):
    frames = noise_frames(20, seed=1)
    path = write_video(tmp_path_factory.mktemp("v") / "gray.mkv", frames)
    return path, frames


@pytest.fixture(scope="module")
def vfr(tmp_path_factory):
    """Variable-frame-rate files: irregular pts in ms (time base 1/1000)."""
    rng = np.random.default_rng(7)
    pts_ms = np.cumsum(np.r_[0, rng.integers(1, 60, 24)]).tolist()  # 25 frames, gaps 1..59 ms
    frames = noise_frames(25, seed=2)
    d = tmp_path_factory.mktemp("vfr")
    mkv = write_video(d / "vfr.mkv", frames, pts=pts_ms, time_base=Fraction(1, 1000))
    mp4 = write_video(d / "vfr.mp4", frames, codec="libx264", pix_fmt="yuv420p", pts=pts_ms,
                      time_base=Fraction(1, 1000))
    return pts_ms, mkv, mp4, frames


@pytest.fixture(scope="module")
def noisy_mp4(tmp_path_factory):
    """60 noise frames of x264 with the index (moov) at the front, as cameras that stream do."""
    frames = noise_frames(60, seed=3, shape=(48, 64))
    path = write_video(tmp_path_factory.mktemp("mp4") / "clip.mp4", frames, codec="libx264",
                       pix_fmt="yuv420p", fps=30, container_options={"movflags": "faststart"})
    return path


def truncate(src, dst, fraction):
    data = Path(src).read_bytes()
    Path(dst).write_bytes(data[: int(len(data) * fraction)])
    return dst


# ---------------------------------------------------------------------------
# containers: pixels
# ---------------------------------------------------------------------------

def test_ffv1_gray_round_trip_is_pixel_exact(gray_mkv):
    path, frames = gray_mkv
    with open_video(path) as src:
        assert src.kind == "container"
        assert src.image_shape == (H, W)
        assert src.dtype == np.uint8
        assert src.fps_hz == 25.0 and src.fps_source == "container"
        out = list(src)
    assert len(out) == len(frames)
    assert [f.index for f in out] == list(range(len(frames)))
    for f, ref in zip(out, frames):
        assert isinstance(f, Frame)
        assert f.image.dtype == np.uint8 and f.image.flags.c_contiguous
        np.testing.assert_array_equal(f.image, ref)
    assert not src.truncated and src.truncation_message == ""


@pytest.mark.parametrize("codec, container", [("libx264", "mp4"), ("ffv1", "mkv")])
def test_yuv420p_luma_is_the_encoded_y_plane(tmp_path, codec, container):
    # Random chroma makes any YUV->BGR->grey path differ from Y by tens of grey levels,
    # so exact equality shows the Y plane is taken directly (x264 qp=0 is lossless).
    ys, arrays = yuv420p_frames(6, seed=4)
    path = write_video(tmp_path / f"y.{container}", arrays, codec=codec, pix_fmt="yuv420p",
                       in_format="yuv420p", options={"qp": "0"} if codec == "libx264" else None)
    with open_video(path) as src:
        out = [f.image for f in src]
    assert len(out) == len(ys)
    for got, y in zip(out, ys):
        np.testing.assert_array_equal(got, y)


@pytest.mark.parametrize("pix_fmt, high, bits", [("gray16le", 65536, 16), ("yuv420p10le", 1024, 10)])
def test_high_bit_depth_gives_uint16_raw_values(tmp_path, pix_fmt, high, bits):
    frames = noise_frames(4, seed=5, dtype=np.uint16, high=high)
    if pix_fmt == "gray16le":
        path = write_video(tmp_path / "g16.mkv", frames, pix_fmt="gray16le", in_format="gray16le")
        expected = frames
    else:
        # build yuv420p10le frames with known Y (chroma mid-grey) through PyAV's planes
        path = tmp_path / "p10.mkv"
        with av.open(str(path), "w") as c:
            s = c.add_stream("ffv1", rate=25)
            s.width, s.height, s.pix_fmt = W, H, pix_fmt
            for y in frames:
                f = av.VideoFrame(W, H, pix_fmt)
                for k, plane in enumerate(f.planes):
                    stride = plane.line_size // 2
                    buf = np.frombuffer(plane, np.uint16).reshape(-1, stride)
                    if k == 0:
                        buf[:H, :W] = y
                    else:
                        buf[:, :] = 512
                for p in s.encode(f):
                    c.mux(p)
            for p in s.encode():
                c.mux(p)
        expected = frames
    with open_video(path) as src:
        assert src.dtype == np.uint16
        assert src.bit_depth == bits
        out = [f.image for f in src]
    assert len(out) == len(expected)
    assert max(int(o.max()) for o in out) > 255
    for got, ref in zip(out, expected):
        np.testing.assert_array_equal(got, ref)


def test_big_endian_16bit_png_in_mov(tmp_path):
    frames = noise_frames(3, seed=6, dtype=np.uint16, high=65536)
    path = write_video(tmp_path / "png16.mov", frames, codec="png", pix_fmt="gray16be", in_format="gray16le")
    with open_video(path) as src:
        out = [f.image for f in src]
    assert out[0].dtype == np.uint16 and out[0].dtype.byteorder in ("=", "<", "|")
    for got, ref in zip(out, frames):
        np.testing.assert_array_equal(got, ref)


def test_rgb_source_falls_back_to_ffmpeg_grey(tmp_path):
    rng = np.random.default_rng(8)
    rgb = [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(3)]
    path = write_video(tmp_path / "rgb.mov", rgb, codec="png", pix_fmt="rgb24", in_format="rgb24")
    with open_video(path) as src:
        out = [f.image for f in src]
    assert src.dtype == np.uint8
    for got, ref in zip(out, rgb):
        # swscale's BT.601 full-range grey vs OpenCV's; they differ only by rounding (<= 1 level)
        diff = np.abs(got.astype(int) - cv2.cvtColor(ref, cv2.COLOR_RGB2GRAY).astype(int))
        assert diff.max() <= 1


# ---------------------------------------------------------------------------
# containers: timestamps and frame range
# ---------------------------------------------------------------------------

def test_constant_rate_mp4_times_are_index_over_fps(tmp_path):
    frames = noise_frames(15, seed=9)
    path = write_video(tmp_path / "cfr.mp4", frames, codec="libx264", pix_fmt="yuv420p", fps=30)
    with open_video(path) as src:
        t = [f.t_s for f in src]
    # the mp4 time base (1/15360) represents i/30 exactly
    assert t == [i / 30 for i in range(15)]


@pytest.mark.parametrize("which", ["mkv", "mp4"])
def test_variable_frame_rate_gives_true_irregular_times(vfr, which):
    pts_ms, mkv, mp4, frames = vfr
    path = mkv if which == "mkv" else mp4
    with open_video(path) as src:
        out = list(src)
    assert [f.index for f in out] == list(range(len(pts_ms)))
    # exact: both sides are the correctly rounded value of the rational pts/1000
    assert [f.t_s for f in out] == [p / 1000 for p in pts_ms]
    if which == "mkv":
        for f, ref in zip(out, frames):
            np.testing.assert_array_equal(f.image, ref)


def test_fps_override_gives_index_over_fps(vfr):
    pts_ms, mkv, _, _ = vfr
    with open_video(mkv, fps_hz=600.0) as src:
        assert src.fps_hz == 600.0 and src.fps_source == "override"
        out = list(src)
    assert [f.t_s for f in out] == [i / 600.0 for i in range(len(pts_ms))]


def test_start_stop_keep_source_indices_and_true_times(vfr):
    pts_ms, mkv, _, frames = vfr
    with open_video(mkv, start=5, stop=12) as src:
        assert src.start == 5 and src.stop == 12
        assert src.n_frames is None or src.n_frames == 7
        first = src.first()
        out = list(src)
        again = list(src)
    assert [f.index for f in out] == list(range(5, 12))
    assert [f.t_s for f in out] == [p / 1000 for p in pts_ms[5:12]]
    assert first.index == 5 and first.t_s == pts_ms[5] / 1000
    np.testing.assert_array_equal(first.image, frames[5])
    assert [(f.index, f.t_s) for f in again] == [(f.index, f.t_s) for f in out]
    assert src.n_frames == 7  # exact after a complete pass
    assert not src.truncated


def test_start_stop_with_fps_override(vfr):
    _, mkv, _, _ = vfr
    with open_video(mkv, fps_hz=100.0, start=3, stop=6) as src:
        assert [(f.index, f.t_s) for f in src] == [(3, 0.03), (4, 0.04), (5, 0.05)]


def test_stop_beyond_end_is_not_truncation(gray_mkv):
    path, frames = gray_mkv
    with open_video(path, start=18, stop=1000) as src:
        out = list(src)
    assert [f.index for f in out] == [18, 19]
    assert not src.truncated


def test_reiteration_and_metadata(gray_mkv):
    path, frames = gray_mkv
    src = open_video(path)
    assert src.n_frames == len(frames)  # from the container duration x rate for mkv
    a = [(f.index, f.t_s, f.image.tobytes()) for f in src]
    b = [(f.index, f.t_s, f.image.tobytes()) for f in src]
    assert a == b and len(a) == len(frames)
    assert src.first().index == 0 and src.first().t_s == 0.0
    src.close()
    assert "gray.mkv" in repr(src)


def test_first_frame_is_decoded_at_open_and_not_decoded_twice(gray_mkv, monkeypatch):
    path, frames = gray_mkv
    calls = []
    real = video_mod._ContainerBackend._open
    monkeypatch.setattr(video_mod._ContainerBackend, "_open",
                        lambda self: calls.append(1) or real(self))
    src = open_video(path)
    assert len(calls) == 1
    np.testing.assert_array_equal(src.first().image, frames[0])
    assert len(list(src)) == len(frames)
    assert len(calls) == 1  # the first pass reused the decoder opened by open_video
    assert len(list(src)) == len(frames)
    assert len(calls) == 2


def test_tacoma_clip_matches_pyav_metadata():
    path = DATA / "pyidi-tacoma-bridge" / "tacoma_bridge.mp4"
    if not path.is_file():
        pytest.skip(f"reference clip not present at {path} (the shared data folder beside the checkout)")
    with av.open(str(path)) as c:
        s = c.streams.video[0]
        declared, rate, shape = s.frames, float(s.average_rate), (s.height, s.width)
    with open_video(path) as src:
        assert src.n_frames == declared
        assert src.image_shape == shape
        assert src.fps_hz == rate and src.fps_source == "container"
        out = [(f.index, f.t_s) for f in src]
    assert len(out) == declared == 248  # SOURCE.md: 248 frames at 30 fps, 334 x 250
    assert out[-1][1] == pytest.approx((declared - 1) / rate, abs=1e-9)
    assert not src.truncated


# ---------------------------------------------------------------------------
# truncated and corrupt containers
# ---------------------------------------------------------------------------

def test_truncated_mp4_keeps_decodable_frames(noisy_mp4, tmp_path, caplog):
    full = [f.image for f in open_video(noisy_mp4)]
    cut = truncate(noisy_mp4, tmp_path / "cut.mp4", 0.6)
    with caplog.at_level(logging.WARNING, logger="optivib"):
        src = open_video(cut)
        assert not src.truncated
        out = list(src)  # must not raise
    assert 0 < len(out) < len(full)
    for f, ref in zip(out, full):
        np.testing.assert_array_equal(f.image, ref)
    assert src.truncated
    msg = src.truncation_message
    assert "cut.mp4" in msg and "\n" not in msg and f"{len(out)} frames kept" in msg
    assert any(r.levelno == logging.WARNING and "cut.mp4" in r.getMessage() for r in caplog.records)


def test_truncated_fragmented_mp4_is_flagged(tmp_path):
    frames = noise_frames(60, seed=10, shape=(48, 64))
    path = write_video(tmp_path / "frag.mp4", frames, codec="libx264", pix_fmt="yuv420p", fps=30,
                       container_options={"movflags": "frag_keyframe+empty_moov"})
    cut = truncate(path, tmp_path / "frag_cut.mp4", 0.6)
    with open_video(cut) as src:
        n = len(list(src))
    assert 0 < n < 60
    assert src.truncated and "frag_cut.mp4" in src.truncation_message


@pytest.mark.parametrize("prefetch", [0, 2])
def test_corrupt_frame_in_the_middle_is_flagged_and_skipped(noisy_mp4, tmp_path, caplog, prefetch):
    data = bytearray(Path(noisy_mp4).read_bytes())
    mid = len(data) // 2
    data[mid: mid + 2000] = bytes(2000)
    bad = tmp_path / "corrupt.mp4"
    bad.write_bytes(bytes(data))
    n_ref = len(list(open_video(noisy_mp4)))
    with caplog.at_level("WARNING"), open_video(bad, prefetch=prefetch) as src:
        frames = list(src)
    skipped = [i for i, _ in src.skipped_frames]
    # the refused packet's frame is missing, flagged by index, and the decoding went on after it
    assert skipped and all(0 < i < n_ref - 1 for i in skipped)
    assert [f.index for f in frames] == [i for i in range(n_ref) if i not in skipped]
    assert not src.truncated
    assert any(f"frame {skipped[0]} could not be decoded" in r.getMessage() for r in caplog.records)
    assert wait_no_prefetch_threads()


def test_truncated_mkv_is_flagged_from_duration(tmp_path):
    frames = noise_frames(60, seed=11, shape=(48, 64))
    path = write_video(tmp_path / "long.mkv", frames, codec="libx264", pix_fmt="yuv420p", fps=30)
    cut = truncate(path, tmp_path / "long_cut.mkv", 0.6)
    with open_video(cut) as src:
        n = len(list(src))
    assert 0 < n < 60
    assert src.truncated and "duration" in src.truncation_message


def test_mp4_cut_before_its_index_is_an_error(tmp_path):
    frames = noise_frames(30, seed=12, shape=(48, 64))
    path = write_video(tmp_path / "noindex.mp4", frames, codec="libx264", pix_fmt="yuv420p")  # moov at end
    cut = truncate(path, tmp_path / "noindex_cut.mp4", 0.6)
    with pytest.raises(OptivibError, match=r"noindex_cut\.mp4: not a readable video.*moov"):
        open_video(cut)


def test_declared_frame_count_larger_than_decoded_is_truncation(noisy_mp4, monkeypatch):
    real = video_mod._ContainerBackend.__init__

    def init(self, path, threads=None):
        real(self, path, threads)
        self.n_declared = 70  # container claims 70 but holds 60

    monkeypatch.setattr(video_mod._ContainerBackend, "__init__", init)
    with open_video(noisy_mp4) as src:
        assert len(list(src)) == 60
    assert src.truncated and "declares 70 frames but only 60" in src.truncation_message


# ---------------------------------------------------------------------------
# bad inputs
# ---------------------------------------------------------------------------

def test_missing_file_folder_and_pattern(tmp_path):
    with pytest.raises(OptivibError, match=r"nothere\.mp4: no such file or folder"):
        open_video(tmp_path / "nothere.mp4")
    with pytest.raises(OptivibError, match=r"nodir: no such file or folder"):
        open_video(tmp_path / "nodir")
    with pytest.raises(OptivibError, match=r"\*\.png: pattern matches no files"):
        open_video(str(tmp_path / "*.png"))
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / "notes.txt").write_text("x")
    with pytest.raises(OptivibError, match=r"empty: no image files"):
        open_video(empty)
    with pytest.raises(OptivibError, match=r"gone\.png: no such image file"):
        open_video([str(tmp_path / "gone.png")])
    with pytest.raises(OptivibError, match=r"empty list"):
        open_video([])


def test_not_a_video(tmp_path):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(np.random.default_rng(0).integers(0, 256, 5000, dtype=np.uint8).tobytes())
    with pytest.raises(OptivibError, match=r"junk\.mp4: not a readable video"):
        open_video(junk)
    text = tmp_path / "notes.txt"
    text.write_text("hello " * 100)
    with pytest.raises(OptivibError, match=r"notes\.txt: not a video"):
        open_video(text)


def test_no_video_stream(tmp_path):
    path = tmp_path / "sound.wav"
    with av.open(str(path), "w") as c:
        s = c.add_stream("pcm_s16le", rate=8000)
        f = av.AudioFrame.from_ndarray(np.zeros((1, 800), np.int16), format="s16", layout="mono")
        f.sample_rate = 8000
        for p in s.encode(f):
            c.mux(p)
    with pytest.raises(OptivibError, match=r"sound\.wav: no video stream found"):
        open_video(path)


@pytest.mark.parametrize("ext, codec, pix", [("avi", "mpeg4", "yuv420p"), ("mkv", "ffv1", "gray")])
def test_zero_frames_fails_at_open(tmp_path, ext, codec, pix):
    path = tmp_path / f"empty.{ext}"
    with av.open(str(path), "w") as c:
        s = c.add_stream(codec, rate=25)
        s.width, s.height, s.pix_fmt = 32, 32, pix
        c.start_encoding()
    with pytest.raises(OptivibError, match=rf"empty\.{ext}: (no frames could be decoded|file ends before)"):
        open_video(path)


def test_start_beyond_end(gray_mkv, tmp_path):
    path, frames = gray_mkv
    with pytest.raises(OptivibError, match=r"gray\.mkv: --start 25 is beyond the end of the source \(20 frames\)"):
        open_video(path, start=25)
    folder = tmp_path / "imgs"
    folder.mkdir()
    for i in range(3):
        cv2.imwrite(str(folder / f"f{i}.png"), np.zeros((4, 5), np.uint8))
    with pytest.raises(OptivibError, match=r"imgs: --start 3 is beyond the end of the source \(3 frames\)"):
        open_video(folder, start=3)


@pytest.mark.parametrize("kwargs, match", [
    ({"start": -1}, r"^--start: expected an integer >= 0, got -1$"),
    ({"start": 1.5}, r"^--start: expected an integer"),
    ({"start": 5, "stop": 5}, r"^--stop: expected a frame number greater than --start \(5\), got 5$"),
    ({"stop": 0}, r"^--stop: expected a frame number greater than --start"),
    ({"fps_hz": 0}, r"^--fps: expected a positive frame rate in Hz, got 0$"),
    ({"fps_hz": float("nan")}, r"^--fps: expected a positive frame rate"),
    ({"prefetch": -2}, r"^prefetch: expected an integer >= 0, got -2$"),
])
def test_invalid_options(gray_mkv, kwargs, match):
    with pytest.raises(OptivibError, match=match):
        open_video(gray_mkv[0], **kwargs)


# ---------------------------------------------------------------------------
# image sequences
# ---------------------------------------------------------------------------

@pytest.fixture
def tiff_folder(tmp_path):
    folder = tmp_path / "tiff"
    folder.mkdir()
    rng = np.random.default_rng(13)
    images = {}
    for i in (1, 2, 10, 11, 3):  # written out of order; natural order is 1 2 3 10 11
        img = rng.integers(0, 65536, (H, W), dtype=np.uint16)
        img[0, 0] = i  # tag
        assert cv2.imwrite(str(folder / f"frame{i}.tif"), img)
        images[i] = img
    (folder / "readme.txt").write_text("not an image")
    (folder / ".frame0.tif").write_bytes(b"hidden junk")
    return folder, images


def test_folder_of_16bit_tiff_natural_order(tiff_folder, caplog):
    folder, images = tiff_folder
    with caplog.at_level(logging.WARNING, logger="optivib"):
        src = open_video(folder)
    assert src.kind == "images" and src.dtype == np.uint16 and src.bit_depth == 16
    assert src.fps_hz is None and src.fps_source == "none"
    assert any("no frame rate is known" in r.getMessage() and "--fps" in r.getMessage()
               for r in caplog.records if r.levelno == logging.WARNING)
    assert [Path(f).name for f in src.files] == ["frame1.tif", "frame2.tif", "frame3.tif",
                                                 "frame10.tif", "frame11.tif"]
    out = list(src)
    assert [f.index for f in out] == [0, 1, 2, 3, 4]
    assert [f.t_s for f in out] == [0.0, 1.0, 2.0, 3.0, 4.0]
    for f, i in zip(out, (1, 2, 3, 10, 11)):
        np.testing.assert_array_equal(f.image, images[i])
    assert max(int(f.image.max()) for f in out) > 255
    assert src.n_frames == 5


def test_glob_pattern_and_fps(tiff_folder):
    folder, images = tiff_folder
    with open_video(str(folder / "frame1*.tif"), fps_hz=50.0, start=1) as src:
        assert src.fps_source == "override"
        out = list(src)
    assert [(f.index, f.t_s) for f in out] == [(1, 1 / 50), (2, 2 / 50)]
    np.testing.assert_array_equal(out[0].image, images[10])
    np.testing.assert_array_equal(out[1].image, images[11])


def test_explicit_list_keeps_given_order(tiff_folder):
    folder, images = tiff_folder
    files = [str(folder / "frame10.tif"), folder / "frame2.tif"]
    with open_video(files) as src:
        out = list(src)
    np.testing.assert_array_equal(out[0].image, images[10])
    np.testing.assert_array_equal(out[1].image, images[2])
    assert src.path == str(folder)


def test_colour_png_is_converted_to_grey(tmp_path):
    rng = np.random.default_rng(14)
    bgr = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    bgra = np.dstack([bgr, np.full((H, W), 255, np.uint8)])
    cv2.imwrite(str(tmp_path / "a1.png"), bgr)
    cv2.imwrite(str(tmp_path / "a2.png"), bgra)
    bgr16 = rng.integers(0, 65536, (H, W, 3), dtype=np.uint16)
    with open_video(tmp_path) as src:
        out = [f.image for f in src]
    ref = cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY)
    np.testing.assert_array_equal(out[0], ref)
    np.testing.assert_array_equal(out[1], ref)
    cv2.imwrite(str(tmp_path / "c16.png"), bgr16)
    one = open_video(tmp_path / "c16.png")  # a single image file is a one-frame sequence
    assert one.dtype == np.uint16
    np.testing.assert_array_equal(one.first().image, cv2.cvtColor(bgr16, cv2.COLOR_BGR2GRAY))


def test_mixed_sizes_name_the_file_and_both_sizes(tmp_path):
    cv2.imwrite(str(tmp_path / "im1.png"), np.zeros((10, 20), np.uint8))
    cv2.imwrite(str(tmp_path / "im2.png"), np.zeros((10, 20), np.uint8))
    cv2.imwrite(str(tmp_path / "im3.png"), np.zeros((12, 20), np.uint8))
    src = open_video(tmp_path)
    with pytest.raises(OptivibError) as err:
        list(src)
    msg = str(err.value)
    assert msg.startswith(str(tmp_path / "im3.png")) and "12x20" in msg and "10x20" in msg
    assert "im1.png" in msg and "\n" not in msg


def test_mixed_dtypes_are_an_error(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((10, 20), np.uint8))
    cv2.imwrite(str(tmp_path / "b.png"), np.zeros((10, 20), np.uint16))
    with pytest.raises(OptivibError, match=r"b\.png: image is 10x20 \(h x w\) uint16 but .*uint8"):
        list(open_video(tmp_path))


def test_unreadable_image_names_the_file(tmp_path):
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((10, 20), np.uint8))
    (tmp_path / "b.png").write_bytes(b"\x89PNG not really")
    src = open_video(tmp_path)
    with pytest.raises(OptivibError, match=r"b\.png: not a readable image"):
        list(src)


@settings(max_examples=50, derandomize=True, deadline=None)
@given(st.lists(st.integers(0, 10**6), min_size=1, max_size=30, unique=True), st.randoms(use_true_random=False))
def test_natural_sort_orders_numbers_numerically(numbers, rnd):
    names = [f"frame{n}.png" for n in numbers]
    rnd.shuffle(names)
    ordered = sorted(names, key=video_mod.natural_sort_key)
    assert ordered == [f"frame{n}.png" for n in sorted(numbers)]


# ---------------------------------------------------------------------------
# .npy stacks
# ---------------------------------------------------------------------------

def test_npy_stack_streams_from_a_memory_map(tmp_path, monkeypatch):
    stack = np.random.default_rng(15).integers(0, 4096, (12, H, W), dtype=np.uint16)
    path = tmp_path / "stack.npy"
    np.save(path, stack)
    modes = []
    real_load = np.load
    monkeypatch.setattr(video_mod.np, "load", lambda *a, **k: modes.append(k.get("mmap_mode")) or real_load(*a, **k))
    with open_video(path, start=2, stop=9, fps_hz=1000.0) as src:
        assert src.kind == "npy" and src.image_shape == (H, W) and src.dtype == np.uint16
        assert src.n_frames == 7
        out = list(src)
    assert modes and set(modes) == {"r"}
    assert [(f.index, f.t_s) for f in out] == [(i, i / 1000) for i in range(2, 9)]
    for f in out:
        np.testing.assert_array_equal(f.image, stack[f.index])
        assert f.image.flags.writeable and f.image.flags.owndata  # a copy, not a view of the map


def test_npy_trailing_channel_and_float(tmp_path, caplog):
    a = np.random.default_rng(16).random((3, 5, 7, 1))
    np.save(tmp_path / "f.npy", a)
    with caplog.at_level(logging.WARNING, logger="optivib"):
        src = open_video(tmp_path / "f.npy")
    assert src.dtype == np.float32 and src.image_shape == (5, 7) and src.fps_source == "none"
    out = list(src)
    assert [f.t_s for f in out] == [0.0, 1.0, 2.0]
    np.testing.assert_array_equal(out[1].image, a[1, :, :, 0].astype(np.float32))
    assert any("no frame rate is known" in r.getMessage() for r in caplog.records)


@pytest.mark.parametrize("shape", [(5, 7), (2, 5, 7, 3), (2, 3, 5, 7, 1), (2, 0, 7)])
def test_npy_bad_shapes(tmp_path, shape):
    np.save(tmp_path / "bad.npy", np.zeros(shape, np.uint8))
    with pytest.raises(OptivibError, match=r"bad\.npy: expected an array of shape \(n_frames, height, width\)"):
        open_video(tmp_path / "bad.npy")


def test_npy_bad_content(tmp_path):
    np.save(tmp_path / "i32.npy", np.zeros((2, 3, 4), np.int32))
    with pytest.raises(OptivibError, match=r"i32\.npy: expected uint8, uint16 or float samples, got int32"):
        open_video(tmp_path / "i32.npy")
    np.save(tmp_path / "empty.npy", np.zeros((0, 3, 4), np.uint8))
    with pytest.raises(OptivibError, match=r"empty\.npy: no frames"):
        open_video(tmp_path / "empty.npy")
    (tmp_path / "text.npy").write_text("not numpy")
    with pytest.raises(OptivibError, match=r"text\.npy: not a readable \.npy array"):
        open_video(tmp_path / "text.npy")


# ---------------------------------------------------------------------------
# prefetch
# ---------------------------------------------------------------------------

@pytest.mark.parametrize("threads", [1, 2])
def test_decoder_threads_give_identical_frames(noisy_mp4, threads):
    ref = [(f.index, f.t_s, f.image.tobytes()) for f in open_video(noisy_mp4)]
    with open_video(noisy_mp4, prefetch=2, decoder_threads=threads) as src:
        assert [(f.index, f.t_s, f.image.tobytes()) for f in src] == ref
    assert wait_no_prefetch_threads()


def test_decoder_threads_must_be_positive(noisy_mp4):
    with pytest.raises(OptivibError, match="decoder_threads"):
        open_video(noisy_mp4, decoder_threads=0)


def test_prefetch_gives_identical_frames(vfr, tiff_folder):
    _, mkv, mp4, _ = vfr
    for source, kw in [(mkv, {}), (mp4, {"start": 3, "stop": 20}), (tiff_folder[0], {"fps_hz": 10.0})]:
        ref = [(f.index, f.t_s, f.image.tobytes()) for f in open_video(source, **kw)]
        with open_video(source, prefetch=3, **kw) as src:
            got = [(f.index, f.t_s, f.image.tobytes()) for f in src]
            again = [(f.index, f.t_s, f.image.tobytes()) for f in src]
        assert got == ref and again == ref
    assert wait_no_prefetch_threads()


def test_prefetch_propagates_truncation_and_errors(noisy_mp4, tmp_path):
    cut = truncate(noisy_mp4, tmp_path / "cut.mp4", 0.6)
    n_ref = len(list(open_video(cut)))
    with open_video(cut, prefetch=2) as src:
        assert len(list(src)) == n_ref
    assert src.truncated and "cut.mp4" in src.truncation_message
    cv2.imwrite(str(tmp_path / "i1.png"), np.zeros((4, 4), np.uint8))
    cv2.imwrite(str(tmp_path / "i2.png"), np.zeros((5, 4), np.uint8))
    with pytest.raises(OptivibError, match=r"i2\.png: image is 5x4"):
        list(open_video([tmp_path / "i1.png", tmp_path / "i2.png"], prefetch=2))
    assert wait_no_prefetch_threads()


def test_prefetch_early_break_does_not_hang(noisy_mp4):
    t0 = time.monotonic()
    with open_video(noisy_mp4, prefetch=2) as src:
        for k, frame in enumerate(src):
            if k == 2:
                break
        it = iter(src)
        assert next(it).index == 0
        del it  # abandoned without close: the finaliser stops the thread
    assert wait_no_prefetch_threads(timeout_s=5.0), "prefetch thread still alive after the consumer stopped"
    assert time.monotonic() - t0 < 5.0


def test_prefetch_memory_is_bounded(tmp_path, monkeypatch):
    for i in range(30):
        cv2.imwrite(str(tmp_path / f"f{i:02d}.png"), np.full((4, 4), i, np.uint8))
    reads = []
    real = video_mod._read_image
    monkeypatch.setattr(video_mod, "_read_image", lambda f: reads.append(f) or real(f))
    src = open_video(tmp_path, prefetch=2)
    it = iter(src)
    next(it)
    time.sleep(0.3)  # let the worker run ahead as far as it can
    # open_video read frame 0; the worker may hold 2 queued frames plus 1 being put
    assert len(reads) <= 1 + 2 + 1 + 1
    it.close()
    assert wait_no_prefetch_threads()
