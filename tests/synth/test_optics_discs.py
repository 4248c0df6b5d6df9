"""The disc scene of the image-model renderer (``synth._optics``) against its definition, sample by sample.

The oracle evaluates each of a cell's ``sub`` x ``sub`` sample points on every disc directly (the documented
definition); the renderer counts the samples per sub-row as runs, so the two agree to rounding.
"""

from __future__ import annotations

import numpy as np

from optivib.synth._optics import DiscScene


def _brute_force(scene: DiscScene, shape, S, offset_xy_px):
    h, w = shape
    m = scene.sub
    # sample points: cell centres at -0.5 + (j + 0.5) / S, samples at -0.5 + (j + (q + 0.5) / m) / S
    xs = -0.5 + (np.arange(w * S)[:, None] + (np.arange(m)[None, :] + 0.5) / m).ravel() / S
    ys = -0.5 + (np.arange(h * S)[:, None] + (np.arange(m)[None, :] + 0.5) / m).ravel() / S
    out = np.full((h * S, w * S), scene.background)
    for x, y, r, v in scene.discs:
        x, y = x + offset_xy_px[0], y + offset_xy_px[1]
        inside = (xs[None, :] - x) ** 2 + (ys[:, None] - y) ** 2 <= r * r
        out += v * inside.reshape(h * S, m, w * S, m).mean(axis=(1, 3))
    return out


def test_discs_are_integrated_sample_by_sample():
    """Overlapping discs of either sign, one crossing the image's corner, one wholly outside, one smaller
    than a cell: every cell equals the direct count of its samples inside each disc."""
    scene = DiscScene(((4.3, 3.7, 2.6, -90.0), (5.1, 4.9, 1.9, 40.0), (0.4, 0.2, 1.3, 70.0),
                       (-6.0, 3.0, 1.0, 50.0), (8.62, 2.1, 0.07, -30.0)), background=120.0)
    for offset in ((0.0, 0.0), (0.137, -0.291), (1.5, 2.25)):
        fast = scene.cells((7, 10), 4, offset)
        np.testing.assert_allclose(fast, _brute_force(scene, (7, 10), 4, offset), rtol=0, atol=1e-12)


def test_a_disc_keeps_its_area():
    """The level integrated over the grid is the disc's area times its level, within the sampling's error:
    samples on a lattice of 1/128 px count a disc of R = 960 lattice steps to within about R^(2/3) = 97
    samples (the Gauss circle problem), 97 / 128^2 = 6e-3 px^2 (measured 0.8-2.2e-3 at three offsets)."""
    scene = DiscScene(((20.3, 19.8, 7.5, 100.0),), background=0.0)
    S = 16
    area_px2 = scene.cells((40, 40), S, (0.21, -0.07)).sum() / S ** 2 / 100.0
    assert abs(area_px2 - np.pi * 7.5 ** 2) < 6e-3


def test_pixels_without_the_fine_grid_equal_the_pixel_matrices_on_the_cells():
    """``pixels`` moves the difference array's running sum onto the pixel matrix; on the same discs, with
    anisotropic optics and a 25 % aperture (rows of the matrices summing to 1), it gives ``My @ cells @ Mx.T``
    to rounding (levels of ~100 summed over ~10^3 cells: 1e-12 relative)."""
    from optivib.synth._optics import ImageModel, _pixel_matrix

    scene = DiscScene(((4.3, 3.7, 2.6, -90.0), (5.1, 4.9, 1.9, 40.0), (0.4, 0.2, 1.3, 70.0),
                       (-6.0, 3.0, 1.0, 50.0), (8.62, 2.1, 0.07, -30.0)), background=120.0)
    model = ImageModel("t", blur_sigma_xy_px=(0.5, 1.1), fill_factor=0.25)
    S, (h, w) = 8, (7, 10)
    My, Mx = _pixel_matrix(h, model, 1.1, S), _pixel_matrix(w, model, 0.5, S)
    for offset in ((0.0, 0.0), (0.137, -0.291), (1.5, 2.25)):
        dense = My @ scene.cells((h, w), S, offset) @ Mx.T
        np.testing.assert_allclose(scene.pixels((h, w), S, offset, My, Mx), dense, rtol=1e-12, atol=0)
