"""The shared frame pipeline: several trackers over one pass, frame by frame, the same numbers."""

from __future__ import annotations

import numpy as np
import pytest

from optivib import OptivibError
from optivib.io import Frame
from optivib.synth import CheckerboardTarget, CircleTarget, Scene, sinusoid
from optivib.track import (CheckerboardTracker, CircleTracker, FeatureTracker, run_trackers, track_checkerboard,
                           track_circles, track_features)


@pytest.fixture(scope="module")
def frames():
    """A checkerboard and a circular target moving differently in one recording (60 frames)."""
    board = CheckerboardTarget((60.3, 60.6), square_px=12.0, trajectory=sinusoid((0.4, 0.3), (2.0, 3.1)))
    disc = CircleTarget((150.2, 58.7), diameter_px=20.0, dark=50.0, light=200.0, plate_px=44.0,
                        trajectory=sinusoid((0.6, 0.2), (1.3, 2.4), (0.5, 1.0)))
    sc = Scene((120, 200), (board, disc), n_frames=60, noise_sigma=2.0, blur_sigma_px=0.8, seed=3)
    return list(sc.frames())


class _Counting:
    """An iterable of frames that counts how often it is iterated."""

    def __init__(self, frames):
        self.frames, self.passes = frames, 0

    def __iter__(self):
        self.passes += 1
        return iter(self.frames)


def _same(a, b):
    for name in ("frame", "t_s", "target_dxy_px", "target_cov_px2", "target_valid", "target_reason", "point_dxy_px",
                 "point_sigma_px", "point_reason"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


def test_several_trackers_one_pass_same_numbers(frames):
    src = _Counting(frames)
    roi = [(125, 35, 50, 50)]
    board, (disc,) = run_trackers(src, [CheckerboardTracker((3, 3), n_template_frames=10),
                                        CircleTracker(rois=roi, names=["disc"])])
    assert src.passes == 1  # decoded once for both
    _same(board[0], track_checkerboard(iter(frames), (3, 3), n_template_frames=10))
    _same(disc, track_circles(iter(frames), rois=roi, names=["disc"])[0])
    assert board[0].target_valid.all() and disc.target_valid.all()


def test_frame_by_frame_equals_the_one_call(frames):
    """start / step / finish as a live source calls them give what the whole-recording call gives."""
    tracker = FeatureTracker(points_xy=[(60.0, 60.0), (48.0, 66.0)], group=False, n_template_frames=5)
    tracker.start(frames[:5])
    for fr in frames[5:]:
        tracker.step(fr)
    live = tracker.finish()
    whole = track_features(iter(frames), points_xy=[(60.0, 60.0), (48.0, 66.0)], group=False, n_template_frames=5)
    assert [t.target for t in live] == [t.target for t in whole] == ["p1", "p2"]
    for a, b in zip(live, whole):
        _same(a, b)


def test_a_frame_of_another_size_is_an_error_naming_it(frames):
    bad = list(frames[:8])
    bad[3] = Frame(index=3, t_s=bad[3].t_s, image=bad[3].image[:-1])  # inside the warm-up buffer
    with pytest.raises(OptivibError, match=r"clip: frame 3 has shape \(119, 200\), expected \(120, 200\)"):
        run_trackers(iter(bad), [CheckerboardTracker((3, 3), n_template_frames=5)], source_name="clip")
    bad = list(frames[:8]) + [Frame(index=8, t_s=1.0, image=frames[8].image[:, 1:])]  # after it
    with pytest.raises(OptivibError, match=r"clip: frame 8 has shape \(120, 199\)"):
        run_trackers(iter(bad), [CheckerboardTracker((3, 3), n_template_frames=5)], source_name="clip")
