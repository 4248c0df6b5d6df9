"""The record's choice between the checkerboard's pre-filtered and unfiltered registrations (issue 13).

Ground truth: the image-model family's own renderer (:mod:`optivib.synth._optics`), noise sigma 2,
240 frames; RMS / CRLB of that image model as in the benchmark (``bench_accuracy.py --psf``).
"""

import numpy as np
import pytest

from optivib.evaluate._psf import psf_case
from optivib.synth._optics import IMAGE_MODELS
from optivib.track import Reason, Tracks
from optivib.track._prefilter import choose_registration

MODELS = {m.name: m for m in IMAGE_MODELS}
N = 240
HONESTY = (0.8, 1.25)


def _case(name: str, motion: str, **tracker_kw):
    return psf_case("checkerboard", MODELS[name], motion, 2.0, n_frames=N, tracker_kw=tracker_kw)


def _choice(name: str, motion: str, **tracker_kw) -> dict:
    return _case(name, motion, **tracker_kw).settings[0]


def test_band_limited_sharpened_camera_gets_the_unfiltered_registration():
    """Blur 0.7 px and firmware sharpening: band-limited, so the pre-filter only costs noise (1.27 x the bound
    with it alone, the benchmark before).  Over every phase the record takes the unfiltered registration by
    its scatter after the locking correction.  Goal of the issue for band-limited images: 1.2 x (measured
    1.00 / 1.03)."""
    case = _case("gauss0.7+sharpen", "large")
    info = case.settings[0]["prefilter_choice"]
    assert info["chosen"] == "unfiltered", info
    assert sum(np.square(info["unfiltered_rms_px"])) < sum(np.square(info["prefiltered_rms_px"]))
    assert np.all(case.ratio <= 1.2), case
    assert np.all((case.honesty >= HONESTY[0]) & (case.honesty <= HONESTY[1])), case


@pytest.mark.parametrize("motion", ["large", "small"])
def test_the_pre_filter_is_kept_unless_the_record_shows_it_costs(motion):
    """A discrete kernel after the pixel's area: aliased, and the unfiltered registration locks so much that
    even corrected it is worse (1.48 against 1.25 x the bound over every phase): the record keeps the
    pre-filtered one.  A small motion (0.15 px) cannot show which locks less, and there the two disagree in
    scale (by 3.6 / 1.7 % of the motion): the filter is kept."""
    info = _choice("area+discrete0.7", motion)["prefilter_choice"]
    assert info["chosen"] == "prefiltered", info
    if motion == "small":
        assert "did not measure the locking" in info["reason"] and "nor do the two agree" in info["reason"]
    else:
        assert sum(np.square(info["unfiltered_rms_px"])) > sum(np.square(info["prefiltered_rms_px"]))


def test_a_small_motion_on_which_the_two_agree_gets_the_one_that_scatters_less():
    """Sharpened band-limited optics moving 0.15 px: the two registrations agree in scale to 0.23 / 0.13 % of
    the motion (under 0.5 % with three standard errors), so neither locks more by a bias that matters, and the
    unfiltered one scatters less.  Goal of the issue for band-limited images: 1.2 x the bound (measured
    1.12 / 1.02, with the filter 1.22 / 1.19); std(e/sigma) measured 1.04 / 0.96."""
    case = _case("gauss0.7+sharpen", "small")
    info = case.settings[0]["prefilter_choice"]
    assert info["chosen"] == "unfiltered" and "agree in scale" in info["method"], info
    assert np.all(np.abs(info["disagreement_per_px"]) < 0.005), info
    assert np.all(case.ratio <= 1.2), case
    assert np.all((case.honesty >= HONESTY[0]) & (case.honesty <= HONESTY[1])), case


def test_a_pre_filter_given_by_the_caller_is_kept():
    settings = _choice("gauss0.7+sharpen", "large", prefilter_sigma_px=0.6)
    assert "prefilter_choice" not in settings and settings["prefilter_sigma_px"] == 0.6


def _tracks(dxy, sigma, valid=None):
    n = len(dxy)
    cov = np.zeros((n, 2, 2))
    cov[:, 0, 0] = cov[:, 1, 1] = sigma ** 2
    valid = np.ones(n, bool) if valid is None else valid
    return Tracks(target="t", frame=np.arange(n), t_s=np.arange(n) / 60.0, point_ref_xy_px=np.array([[50.3, 40.7]]),
                  point_dxy_px=dxy[:, None, :].copy(), point_sigma_px=np.full((n, 1), sigma),
                  point_valid=np.ones((n, 1), bool), point_reason=np.zeros((n, 1), np.int8),
                  target_ref_xy_px=np.array([50.3, 40.7]), target_dxy_px=dxy.copy(), target_cov_px2=cov,
                  target_valid=valid, target_reason=np.where(valid, int(Reason.OK), int(Reason.NOT_CONVERGED)),
                  settings={"prefilter_sigma_px": 0.6})


def test_unfiltered_registration_that_fails_more_often_is_not_taken():
    t = np.arange(300) / 60.0
    true = np.stack([2.5 * np.sin(2 * np.pi * 0.9 * t), 2.0 * np.sin(2 * np.pi * 1.3 * t)], axis=1)
    f = _tracks(true, 0.0012)
    valid = np.ones(300, bool)
    valid[::50] = False  # 2 % of the frames
    u = _tracks(true, 0.001, valid)
    chosen, use_u = choose_registration(f, u, f, u)
    assert not use_u and "held on 294 of the 300" in chosen.settings["prefilter_choice"]["reason"]


def test_sigma_follows_the_unfiltered_record_down_on_a_colour_lattice():
    """Bayer on a board of 20.4 px squares: the record takes the unfiltered registration (1.08 against 1.24 mpx
    of scatter), whose per-frame sigma holds the lattice's misfit at other phases - 3 to 4 x the error in
    variance.  The scatter about the locking fit scales it down (by 0.42 in sigma; std(e/sigma) was 0.73 when
    that scale could go no lower than 0.5)."""
    case = psf_case("checkerboard", MODELS["bayer+gauss0.5"], "large", 2.0, n_frames=N, board_pitch_px=20.4)
    assert np.all(case.ratio <= 1.5), case
    assert np.all((case.honesty >= HONESTY[0]) & (case.honesty <= HONESTY[1])), case


def test_the_filter_rises_for_sharp_edges_only_where_they_sit_at_one_phase():
    """The anti-aliasing target: 1 px, plus 1.2 px per px of edge sigma below 0.65 px (at most 1.4 px),
    scaled by the edges' phase coherence (the larger axis; NaN counts as 1, the safe side)."""
    from optivib.track._checkerboard import _blur_target_px

    assert _blur_target_px(0.5, (1.0, 1.0)) == pytest.approx(1.18, abs=1e-12)
    assert _blur_target_px(0.5, (np.nan, np.nan)) == pytest.approx(1.18, abs=1e-12)
    assert _blur_target_px(0.5, (0.0, 0.0)) == pytest.approx(1.0, abs=1e-12)
    assert _blur_target_px(0.5, (0.2, np.nan)) == pytest.approx(1.0 + 1.2 * 0.2 * 0.15, abs=1e-12)
    assert _blur_target_px(0.5, (0.1, 0.3)) == pytest.approx(1.0 + 1.2 * 0.3 * 0.15, abs=1e-12)
    assert _blur_target_px(0.1, (1.0, 1.0)) == pytest.approx(1.4, abs=1e-12)
    assert _blur_target_px(0.8, (1.0, 1.0)) == pytest.approx(1.0, abs=1e-12)


def test_sharp_edges_that_spread_over_the_phases_are_not_filtered_more():
    """Sharpened band-limited optics (their edges read 0.50 px) on a board of 20.4 px squares, whose edges
    spread over the sub-pixel phases (coherence 0.05-0.10): the filter no longer rises for the sharp edges
    (1.06 px before, 1.29 / 1.26 x the bound at 0.15 px pooled over 8 seeds; now 0.88 px), so the
    small motion, which the record's choice cannot help, meets the band-limited goal of 1.2 x (measured 1.19 /
    1.16, std(e/sigma) 1.00 / 0.97; pooled over 8 seeds 1.21 / 1.18 +- 0.01, just over it)."""
    case = psf_case("checkerboard", MODELS["gauss0.7+sharpen"], "small", 2.0, n_frames=N, board_pitch_px=20.4)
    assert np.all(case.ratio <= 1.2), case
    assert np.all((case.honesty >= HONESTY[0]) & (case.honesty <= HONESTY[1])), case
