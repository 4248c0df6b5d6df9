"""The camera-minus-reference figure says what its sigma band holds (issue 16): the vision's sigma only."""

from __future__ import annotations

import numpy as np

from optivib.align import compare_series
from optivib.report._compare_plots import plot_difference


def _comparison(ref_noise_mm, sigma_vis_mm=0.002, seed=0):
    rng = np.random.default_rng(seed)
    t_ref = np.arange(0, 10, 1e-3)
    t_vis = np.arange(1, 9, 1 / 100)
    ref = np.sin(t_ref) + rng.normal(0, ref_noise_mm, t_ref.size)
    vis = np.sin(t_vis) + rng.normal(0, sigma_vis_mm, t_vis.size)
    return compare_series(t_vis, vis, t_ref, ref, sigma_vis=sigma_vis_mm, unit="mm")


def test_a_band_too_narrow_to_see_is_said_and_the_fraction_explained():
    c = _comparison(ref_noise_mm=0.2)  # the reference 100x noisier than the camera
    fig = plot_difference(c)
    ax = fig.axes[0]
    label = ax.collections[0].get_label()
    assert "of the difference inside; the reference's error is not in it" in label
    assert c.fraction_within_2sigma < 0.1  # the reference's noise, not a failing sigma
    texts = [t.get_text() for t in ax.texts]
    assert any("too narrow to see here" in t for t in texts), texts


def test_a_visible_band_gets_no_note():
    c = _comparison(ref_noise_mm=0.0005)
    texts = [t.get_text() for t in plot_difference(c).axes[0].texts]
    assert not any("too narrow" in t for t in texts)
