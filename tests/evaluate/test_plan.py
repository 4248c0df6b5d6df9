"""The accuracy planner: bound from the rendered target, conversion to arcsec/mm, target-size recommendation."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from optivib import OptivibError
from optivib.cli.main import main
from optivib.evaluate._plan import ARCSEC, MIN_DIAMETER_PX, diameter_px, plan_precision, recommend_diameter


def test_image_diameter_and_length_conversion():
    # 10 mm at 31.417 m through 1.963"/px: atan(1e-2 / 31.417) / (1.963") = 33.4 px
    assert diameter_px(31.417, 10.0, 1.963) == pytest.approx(math.atan(0.01 / 31.417) / (1.963 * ARCSEC), rel=1e-12)
    p = plan_precision(31.417, 10.0, 1.963, n_frames=100)
    assert p.single_arcsec == pytest.approx(p.crlb_px * 1.963, rel=1e-12)  # no turbulence: the bound alone
    assert p.single_mm == pytest.approx(31.417 * math.tan(p.single_arcsec * ARCSEC) * 1000.0, rel=1e-12)  # b = d tan
    assert p.averaged_mm == pytest.approx(p.single_mm / 10.0, rel=1e-12)  # mean of 100 independent frames
    assert p.detectable


def test_bound_scales_with_noise_and_target_size():
    a = plan_precision(20.0, 5.0, 1.963, noise_sigma=2.0)
    b = plan_precision(20.0, 5.0, 1.963, noise_sigma=4.0)
    assert b.crlb_px == pytest.approx(2.0 * a.crlb_px, rel=1e-6)  # the bound is linear in the noise sigma
    big = plan_precision(20.0, 20.0, 1.963)
    # the edge information grows with the circumference: four times the diameter, half the sigma (to ~10 %:
    # the edge curvature and pixel sampling change a little with size)
    assert big.crlb_px == pytest.approx(a.crlb_px / 2.0, rel=0.1)


def test_monte_carlo_detector_is_close_to_the_bound():
    p = plan_precision(12.5, 5.0, 1.963, monte_carlo=60)
    # 60 frames give the scatter to ~ 1/sqrt(120) = 9 %; the detector is within ~1.1 x the bound
    assert p.crlb_px * 0.75 < p.monte_carlo_px < p.crlb_px * 1.35
    assert p.single_arcsec == pytest.approx(max(p.crlb_px, p.monte_carlo_px) * 1.963, rel=1e-9)


def test_recommendation_is_the_smallest_sufficient_target():
    goal = 0.001  # mm, single frame, at 31.4 m (the smallest detectable target gives ~0.002 mm)
    p = recommend_diameter(goal, 31.417, 1.963)
    assert p is not None and p.single_mm <= goal
    smaller = plan_precision(31.417, p.target_diameter_mm / 1.03, 1.963)
    assert smaller.single_mm > goal  # bisection to 1 %: 3 % smaller no longer reaches it
    # averaging: a far smaller target suffices, but never below the detectable size
    q = recommend_diameter(goal, 31.417, 1.963, averaged=True)
    assert q.diameter_px >= MIN_DIAMETER_PX * 0.999 and q.target_diameter_mm <= p.target_diameter_mm
    # turbulence sets a floor no target removes: 0.3" is 0.046 mm at 31.4 m, above the goal for any size.
    # The search stops at 300 mm (a 1000 px disc, 0.6 GB to render; the default 1000 mm is 3300 px and
    # 5 GB); without turbulence the same search reaches the goal, so the None is the floor's
    assert recommend_diameter(0.01, 31.417, 1.963, turbulence_arcsec=0.3, max_diameter_mm=300.0) is None
    assert recommend_diameter(0.01, 31.417, 1.963, max_diameter_mm=300.0) is not None


def test_plan_cli(tmp_path, capsys):
    js = tmp_path / "plans" / "plan.json"  # folders created as the other commands do (issue 16)
    png = tmp_path / "figs" / "plan.png"
    code = main(["plan", "--distance", "31.4", "--target-diameter", "10", "--angular-resolution", "1.963",
                 "--required", "0.02", "--json", str(js), "--plot", str(png)])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "smallest target reaching 0.02 mm" in out
    rec = json.loads(js.read_text())
    assert rec["plans"][0]["target_diameter_mm"] == 10.0 and rec["recommended"]["single_mm"] <= 0.02
    assert png.stat().st_size > 10_000
    code = main(["plan", "--distance", "-3", "--target-diameter", "10", "--angular-resolution", "1.963"])
    _, err = capsys.readouterr()
    assert code == 1 and "--distance -3" in err and len(err.strip().splitlines()) == 1
    code = main(["plan", "--distance", "3", "--angular-resolution", "1.963"])
    _, err = capsys.readouterr()
    assert code == 1 and "--target-diameter" in err
    with pytest.raises(OptivibError, match="--frames 0"):
        plan_precision(3.0, 1.0, 1.963, n_frames=0)
    assert np.isfinite(plan_precision(3.0, 1.0, 1.963).crlb_px)


def test_the_plan_plot_draws_coinciding_curves_once():
    """Under strong turbulence every target size gives the same precision: one line, labelled so,
    instead of six on top of each other (issue 16); without turbulence one line per size."""
    from optivib.report._plan_plots import plot_plan, precision_curves

    dist = np.array([10.0, 20.0, 40.0])
    for turb, n_lines in ((5.0, 1), (0.0, 3)):
        curves = precision_curves([40.0, 60.0, 80.0], dist, 1.963, turbulence_arcsec=turb)
        fig = plot_plan([], curves)
        labels = [ln.get_label() for ln in fig.axes[1].lines]
        assert len(labels) == n_lines, labels
        assert ("turbulence-limited" in labels[0]) == (n_lines == 1)
