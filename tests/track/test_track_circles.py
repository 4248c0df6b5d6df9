"""Tracking several circular targets: identity, loss and re-acquisition, motion compensation."""

from __future__ import annotations

import numpy as np
import pytest

from optivib import OptivibError
from optivib.geometry import relative_to_references
from optivib.io import Frame
from optivib.synth import CircleTarget, Scene, sinusoid
from optivib.track import Reason, track_circles

FPS = 20.0


def _target(c, d=18.0, traj=None, name="c"):
    kw = {} if traj is None else {"trajectory": traj}
    return CircleTarget(center_xy_px=c, diameter_px=d, dark=50.0, light=200.0, plate_px=2.2 * d, name=name, **kw)


def _truth_error(tr, scene, i):
    """Tracked minus true position of target ``i`` over the valid frames, px; and the sigmas."""
    true = scene.target_xy_px(i)
    ok = tr.target_valid
    return (tr.target_xy_px - true)[ok], np.sqrt(np.stack([tr.target_cov_px2[ok, 0, 0],
                                                           tr.target_cov_px2[ok, 1, 1]], axis=1))


def test_three_targets_keep_their_identity():
    tgs = (_target((40.3, 40.6), traj=sinusoid((3.0, 2.0), (0.7, 1.1))),
           _target((110.8, 42.1), 14.0, traj=sinusoid((2.5, 3.0), (0.9, 0.6), (1.0, 2.0))),
           _target((75.2, 100.4), 22.0, traj=sinusoid((4.0, 1.0), (0.5, 1.3))))
    sc = Scene((140, 160), tgs, n_frames=60, fps_hz=FPS, background=200.0, blur_sigma_px=0.8, noise_sigma=2.0,
               seed=4)
    tracks = track_circles(sc.frames(), names=["a", "b", "c"], source_name="synthetic")
    assert [t.target for t in tracks] == ["a", "b", "c"]
    # names follow the sorted order of the first frame: rows first (a and b share a row), then columns
    for i, tr in enumerate(tracks):
        assert tr.target_valid.all()
        err, sig = _truth_error(tr, sc, i)
        # the reference is the first frame's own centre, so err holds that frame's error as a constant:
        # with sigma ~ 0.005 px every error is far inside 0.05 px, a swap would be tens of px
        assert np.max(np.abs(err)) < 0.05
        d = err - err[0]
        assert np.all(np.abs(d) < 6 * np.sqrt(sig ** 2 + sig[0] ** 2))  # every displacement within 6 sigma
        assert tr.kind == "circle" and tr.n_points == 1
        np.testing.assert_allclose(np.nanmedian(tr.ellipse_px[:, 2] + tr.ellipse_px[:, 3]), tgs[i].diameter_px,
                                   atol=0.3)  # diameter (the edge-spread model shifts the radius slightly)


def _frames_with(scene, edit):
    for fr in scene.frames():
        img = fr.image.copy()
        edit(fr.index, img)
        yield Frame(index=fr.index, t_s=fr.t_s, image=img)


def test_occluded_target_is_invalid_not_swapped_and_comes_back():
    # a and b are alike and 36 px apart; b is covered in frames 10-19 while a moves towards b's place
    tgs = (_target((40.2, 50.4), traj=sinusoid((6.0, 0.0), (0.5, 0.5))), _target((76.6, 50.1)))
    sc = Scene((100, 120), tgs, n_frames=40, fps_hz=FPS, background=200.0, blur_sigma_px=0.8, noise_sigma=2.0,
               seed=5)

    def cover(k, img):
        if 10 <= k < 20:
            img[30:72, 58:98] = 200

    a, b = track_circles(_frames_with(sc, cover), names=["a", "b"])
    assert not b.target_valid[10:20].any()
    assert set(b.target_reason[10:20]) <= {Reason.NOT_ACQUIRED, Reason.AMBIGUOUS}
    assert b.target_valid[21:].all() and a.target_valid.all()  # back as soon as it is visible again
    for i, tr in enumerate((a, b)):
        err, _ = _truth_error(tr, sc, i)
        assert np.max(np.abs(err)) < 0.05  # never the other target's position


def test_target_leaving_the_image_is_invalid_and_reacquired():
    # moves 30 px left from x = 28: its disc crosses the left border for part of the record
    tgs = (_target((28.4, 40.3), 16.0, traj=sinusoid((30.0, 0.0), (0.25, 0.25))), _target((90.5, 40.2), 16.0))
    sc = Scene((80, 120), tgs, n_frames=80, fps_hz=FPS, background=200.0, blur_sigma_px=0.8, noise_sigma=2.0,
               seed=6)
    a, b = track_circles(sc.frames(), names=["a", "b"])
    x = sc.target_xy_px(0)[:, 0]
    out = x < 8.0 + 2.0  # radius 8 px plus the edge band: cut by the border
    assert not a.target_valid[out].any()
    inside = x > 8.0 + 6.0
    assert a.target_valid[inside].mean() > 0.95  # re-acquired when it comes back
    assert b.target_valid.all()
    err, _ = _truth_error(a, sc, 0)
    assert np.max(np.abs(err)) < 0.05


def test_shake_compensation_within_the_noise():
    # the camera shakes by 3 px, far more than the target's 0.3 px vibration; a static reference sees the shake
    shake = sinusoid((3.0, 2.0), (1.3, 0.8), (0.3, 1.1))
    vib = sinusoid((0.3, 0.2), (3.1, 4.7))
    tgs = (_target((45.3, 50.2), traj=vib), _target((120.6, 48.9), 20.0))
    sc = Scene((100, 170), tgs, n_frames=120, fps_hz=FPS, background=200.0, blur_sigma_px=0.8, noise_sigma=2.0,
               camera_shake=shake, seed=7)
    tip, ground = track_circles(sc.frames(), names=["tip", "ground"])
    raw_err = tip.target_dxy_px - (vib(sc.t_s) - vib(sc.t_s[:1]))
    assert np.sqrt(np.mean(raw_err ** 2)) > 1.0  # uncompensated: the shake is in the measurement
    comp, ref = relative_to_references([tip, ground], ["ground"])
    assert ref is ground and comp.settings["compensated_by"] == ["ground"]
    err = comp.target_dxy_px - (vib(sc.t_s) - vib(sc.t_s[:1]))
    err = err - err.mean(axis=0)  # the datum: both first-frame centres' errors
    sig = np.sqrt(np.stack([comp.target_cov_px2[:, 0, 0], comp.target_cov_px2[:, 1, 1]], axis=1))
    # within the noise: the std of the error matches the propagated sigma (target and reference combined)
    ratio = np.std(err / sig, axis=0)
    assert np.all((ratio > 0.75) & (ratio < 1.3)), ratio  # 120 samples: the ratio is known to ~ 7 %
    assert np.sqrt(np.mean(err ** 2)) < 0.02
    # the compensated sigma includes the reference's
    assert np.all(comp.target_cov_px2[:, 0, 0] > tip.target_cov_px2[:, 0, 0])


def test_reference_invalid_makes_the_compensated_sample_invalid():
    tgs = (_target((40.3, 40.2)), _target((100.4, 40.6)))
    sc = Scene((80, 140), tgs, n_frames=12, fps_hz=FPS, background=200.0, blur_sigma_px=0.8, noise_sigma=2.0, seed=8)

    def cover(k, img):
        if k in (5, 6):
            img[15:66, 75:126] = 200

    a, ref = track_circles(_frames_with(sc, cover), names=["a", "ref"])
    comp, _ = relative_to_references([a, ref], ["ref"])
    assert a.target_valid.all() and not comp.target_valid[5:7].any() and comp.target_valid[7:].all()
    assert set(comp.target_reason[5:7]) == {Reason.REFERENCE_INVALID}
    with pytest.raises(OptivibError, match="--reference nope: no such target"):
        relative_to_references([a, ref], ["nope"])
    with pytest.raises(OptivibError, match="every target is a reference"):
        relative_to_references([a, ref], ["a", "ref"])


def test_first_frame_errors():
    sc = Scene((60, 60), (), n_frames=2, background=200.0, noise_sigma=2.0)
    with pytest.raises(OptivibError, match="no circular target found in frame 0"):
        track_circles(sc.frames(), source_name="empty.npy")
    tgs = (_target((20.3, 30.2), 12.0), _target((44.3, 30.2), 12.0))
    sc = Scene((60, 70), tgs, n_frames=2, background=200.0, noise_sigma=2.0)
    with pytest.raises(OptivibError, match="2 circular targets found in frame 0, expected 1"):
        track_circles(sc.frames(), n_targets=1)
    with pytest.raises(OptivibError, match="--name given 1 time"):
        track_circles(sc.frames(), names=["x"])
    with pytest.raises(OptivibError, match="2 circular targets in --roi 1"):
        track_circles(sc.frames(), rois=[(0, 0, 70, 60)])
