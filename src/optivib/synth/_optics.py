"""A family of camera image models for accuracy tests: optics, pixel aperture, in-camera processing, codecs.

Independent of :mod:`optivib.synth._render` (whose frames are a Gaussian-blurred scene integrated over
the whole pixel, exactly): here the scene is integrated exactly over the cells of a fine grid
(``oversample`` cells per pixel and axis), the optics are applied there, each pixel then integrates
the cells of its aperture, and what a camera does to the sampled image follows:

1. the scene's exact mean over each fine cell (:class:`BoardScene`, :class:`DiscScene`);
2. optics on the fine grid: a Gaussian blur (``blur_sigma_xy_px``, anisotropic if the two differ) and/or
   defocus (a uniform disc, ``defocus_radius_px``);
3. the pixel aperture: the mean over the central ``fill_factor`` of the pixel per axis (1: the whole
   pixel; 0.5 and 0.25: microlens-less sensors with a small photodiode), at pixel centres on the
   integer grid (x = column, y = row);
4. after sampling: a discrete (sampled) Gaussian kernel (``discrete_sigma_px``, as image processors
   filter), unsharp-mask sharpening (``sharpen``: ``I + a (I - G_1px * I)``), Bayer mosaic + bilinear
   demosaicing + white balance + BT.601 luma (``bayer``);
5. additive white Gaussian noise and 8-bit rounding;
6. a codec: JPEG at ``quality`` or H.264 (libx264, yuv420p) at ``crf``.

Steps 1-4 are linear in the scene and continuous in its position, so the noise-free frames of steps
1-4 have an exact derivative with respect to the motion (central differences,
:func:`model_jacobian`), which gives the Cramer-Rao bound of *that* image model.  The fine grid's
cells are exact area means, so the only approximation is the optics' kernel sampled at ``1/oversample``
px (it is integrated over each cell for the Gaussian), which moves an edge's centroid by far less than
1e-4 px at 32 cells (separable scenes and optics) and < 4e-4 px at 16 (the rest).
"""

from __future__ import annotations

import functools
import io
from dataclasses import dataclass
from fractions import Fraction

import numpy as np
from scipy import ndimage, signal, sparse, special

__all__ = ["ImageModel", "BoardScene", "DiscScene", "IMAGE_MODELS", "render_model", "clean_frames", "model_jacobian",
           "large_motion", "small_motion"]


@dataclass(frozen=True)
class ImageModel:
    """How a camera forms the image (see the module docstring for the order of the steps)."""

    name: str
    blur_sigma_xy_px: tuple[float, float] = (0.0, 0.0)
    defocus_radius_px: float = 0.0
    fill_factor: float = 1.0
    discrete_sigma_px: float = 0.0
    sharpen: float = 0.0
    bayer: bool = False
    codec: str | None = None          # None, "jpeg" or "h264"
    quality: int = 0                  # JPEG quality (0-100) or x264 crf

    @property
    def band_limited(self) -> bool:
        """Blurred enough before sampling that no estimator suffers pixel locking (total edge sigma >= 0.7 px
        on both axes from the optics alone)."""
        s = min(self.blur_sigma_xy_px)
        s_def = self.defocus_radius_px / 2.0  # a disc of radius R has sigma R/2 per axis
        return float(np.hypot(s, s_def)) >= 0.7


#: The family the accuracy table runs over.
IMAGE_MODELS = (
    ImageModel("gauss0.7", blur_sigma_xy_px=(0.7, 0.7)),
    ImageModel("gauss0.7+sharpen", blur_sigma_xy_px=(0.7, 0.7), sharpen=0.8),
    ImageModel("aniso0.5x1.1", blur_sigma_xy_px=(0.5, 1.1)),
    ImageModel("area+discrete0.7", discrete_sigma_px=0.7),
    ImageModel("fill100+gauss0.5", blur_sigma_xy_px=(0.5, 0.5)),
    ImageModel("fill50+gauss0.5", blur_sigma_xy_px=(0.5, 0.5), fill_factor=0.5),
    ImageModel("fill25+gauss0.5", blur_sigma_xy_px=(0.5, 0.5), fill_factor=0.25),
    ImageModel("defocus1.5", defocus_radius_px=1.5),
    ImageModel("bayer+gauss0.5", blur_sigma_xy_px=(0.5, 0.5), bayer=True),
    ImageModel("jpeg90+gauss0.7", blur_sigma_xy_px=(0.7, 0.7), codec="jpeg", quality=90),
    ImageModel("h264crf18+gauss0.7", blur_sigma_xy_px=(0.7, 0.7), codec="h264", quality=18),
    ImageModel("h264crf23+gauss0.7", blur_sigma_xy_px=(0.7, 0.7), codec="h264", quality=23),
)


# -- scenes: exact means over the cells of a fine grid ------------------------------------------------

def _cell_edges(n_px: int, S: int) -> np.ndarray:
    """Coordinates (px) of the boundaries of the ``n_px * S`` fine cells along one axis (pixel 0 spans -0.5..0.5)."""
    return -0.5 + np.arange(n_px * S + 1) / S


@dataclass(frozen=True)
class BoardScene:
    """An axis-aligned checkerboard of ``squares`` squares of ``square_px`` (dark square at the top left) on a
    light plate, centred at ``center_xy_px`` (the worst case for pixel locking: every edge at one phase)."""

    center_xy_px: tuple[float, float]
    squares: tuple[int, int] = (4, 4)
    square_px: float = 20.0
    dark: float = 40.0
    light: float = 210.0

    def _antiderivatives(self, u: np.ndarray, c: float, n: int):
        """Integrals from -inf to ``u`` of the board's indicator b and of its alternating sign q (+1 first)."""
        a = self.square_px
        t = np.clip(u - (c - 0.5 * n * a), 0.0, n * a)
        k = np.floor(t / a)
        r = t - k * a
        # sum of the full squares (+a, -a, ...) then the part of the current one
        full = np.where(k % 2 == 1, a, 0.0)
        q = full + np.where(k % 2 == 0, 1.0, -1.0) * r
        q = np.where(t >= n * a, np.where(n % 2 == 1, a, 0.0), q)
        return t, q

    def terms(self, shape: tuple[int, int], S: int, offset_xy_px):
        """The cell means as a sum of separable terms ``const + sum_k c_k outer(v_y, v_x)``: ``(const, [(c, vy, vx)])``."""
        h, w = shape
        cx = self.center_xy_px[0] + float(offset_xy_px[0])
        cy = self.center_xy_px[1] + float(offset_xy_px[1])
        bx, qx = (np.diff(v) * S for v in self._antiderivatives(_cell_edges(w, S), cx, self.squares[0]))
        by, qy = (np.diff(v) * S for v in self._antiderivatives(_cell_edges(h, S), cy, self.squares[1]))
        # dark where q(x) q(y) = +1: light - (light - dark) (b b + q q) / 2
        c = -0.5 * (self.light - self.dark)
        return float(self.light), [(c, by, bx), (c, qy, qx)]

    def cells(self, shape: tuple[int, int], S: int, offset_xy_px) -> np.ndarray:
        const, terms = self.terms(shape, S, offset_xy_px)
        return const + sum(c * np.outer(vy, vx) for c, vy, vx in terms)


@dataclass(frozen=True)
class DiscScene:
    """Discs ``(x, y, radius, level change)`` on a uniform background; the cell means of each disc's
    indicator are integrated with ``sub`` x ``sub`` samples per fine cell (counted per sub-row, where the
    samples inside are one run, so the cost grows with the discs' rims, not their areas)."""

    discs: tuple[tuple[float, float, float, float], ...]
    background: float = 200.0
    sub: int = 8

    @staticmethod
    def speckle(shape: tuple[int, int], n: int, seed: int, *, radius_px=(1.5, 3.5), border_px: int = 12,
                background: float = 128.0, contrast: float = 90.0) -> "DiscScene":
        """Random sharp dots (a sprayed speckle pattern) of either sign, kept ``border_px`` from the edges."""
        rng = np.random.default_rng(seed)
        h, w = shape
        xs = rng.uniform(border_px, w - border_px, n)
        ys = rng.uniform(border_px, h - border_px, n)
        rs = rng.uniform(*radius_px, n)
        vs = rng.choice([-1.0, 1.0], n) * rng.uniform(0.5, 1.0, n) * contrast
        return DiscScene(tuple(zip(xs, ys, rs, vs)), background=background)

    def _difference_array(self, shape: tuple[int, int], S: int, offset_xy_px):
        """The cell means less the background as two sparse parts, each ``(flat index, weight)``: a
        difference array along the rows (``(H, W + 1)``, its running sum over a row is the cells between a
        run's first and last) and the runs' first and last cells (``(H, W)``), for fine grids of ``(H, W)``."""
        h, w = shape
        H, W, m = h * S, w * S, self.sub
        D = np.asarray(self.discs, float).reshape(-1, 4)
        x, y = D[:, 0] + float(offset_xy_px[0]), D[:, 1] + float(offset_xy_px[1])
        r, v = D[:, 2], D[:, 3]
        # every sub-row (m per row of cells) that a disc crosses: the sub-samples inside it form one run
        s0 = np.clip(np.floor((y - r + 0.5) * S * m).astype(int) - 1, 0, H * m)
        s1 = np.clip(np.ceil((y + r + 0.5) * S * m).astype(int) + 1, 0, H * m)
        g, s = _runs(s0, s1)
        sy = -0.5 + (s // m + (s % m + 0.5) / m) / S - y[g]
        t = r[g] * r[g] - sy * sy
        crossed = t >= 0
        g, s, half = g[crossed], s[crossed], np.sqrt(t[crossed])
        xs = (x[g] + 0.5) * S * m - 0.5  # the centre in sub-columns
        u0 = np.clip(np.ceil(xs - half * S * m), 0, W * m).astype(int)
        u1 = np.clip(np.floor(xs + half * S * m) + 1, 0, W * m).astype(int)
        ok = u1 > u0
        g, row, u0, u1 = g[ok], s[ok] // m, u0[ok], u1[ok]
        wgt = v[g] / (m * m)
        # a run's first and last cells take their count of sub-columns, the cells between m each (a
        # difference array along the row); the counts are whole numbers, scaled by the disc's level / m^2
        ca, cb = u0 // m, (u1 - 1) // m
        one, many = ca == cb, ca != cb
        between = cb > ca + 1
        n_end = np.concatenate([np.where(one, u1 - u0, (ca + 1) * m - u0), (u1 - cb * m)[many]])
        at_end = np.concatenate([row * W + ca, (row * W + cb)[many]])
        at_between = np.concatenate([(row * (W + 1) + ca + 1)[between], (row * (W + 1) + cb)[between]])
        w_between = np.concatenate([wgt[between], -wgt[between]]) * m
        return (at_between, w_between), (at_end, np.concatenate([wgt, wgt[many]]) * n_end)

    def cells(self, shape: tuple[int, int], S: int, offset_xy_px) -> np.ndarray:
        H, W = shape[0] * S, shape[1] * S
        (at_between, w_between), (at_end, w_end) = self._difference_array(shape, S, offset_xy_px)
        out = np.bincount(at_between, weights=w_between, minlength=H * (W + 1)).reshape(H, W + 1)
        np.cumsum(out, axis=1, out=out)
        out = out[:, :W]
        out += np.bincount(at_end, weights=w_end, minlength=H * W).reshape(H, W)
        out += float(self.background)
        return out

    def pixels(self, shape: tuple[int, int], S: int, offset_xy_px, My: np.ndarray, Mx: np.ndarray) -> np.ndarray:
        """``My @ cells @ Mx.T`` for pixel matrices whose rows sum to 1, without the fine grid: the difference
        array's running sum moves onto ``Mx`` (its reversed cumulative sum along the cells), and both sparse
        parts multiply it as sparse matrices (the numbers of :meth:`cells` to rounding; 1.3-1.8 x faster on a
        speckle of 200 dots, 7 x on one disc)."""
        H, W = shape[0] * S, shape[1] * S
        (at_between, w_between), (at_end, w_end) = self._difference_array(shape, S, offset_xy_px)
        B = sparse.csr_matrix((w_between, np.divmod(at_between, W + 1)), shape=(H, W + 1))
        E = sparse.csr_matrix((w_end, np.divmod(at_end, W)), shape=(H, W))
        R = np.zeros((W + 1, Mx.shape[0]))
        R[:W] = np.cumsum(Mx.T[::-1], axis=0)[::-1]  # R[j] = sum over the cells c >= j of Mx[:, c]
        return float(self.background) + My @ (B @ R + E @ Mx.T)


def _runs(starts: np.ndarray, stops: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The members of the runs ``[starts[k], stops[k])``, as (run index, value) arrays."""
    n = np.maximum(stops - starts, 0)
    owner = np.repeat(np.arange(n.size), n)
    return owner, np.arange(owner.size) - np.repeat(np.cumsum(n) - n, n) + starts[owner]


# -- image formation ---------------------------------------------------------------------------------

def _cell_gaussian(sigma_cells: float) -> np.ndarray:
    """1-D Gaussian integrated over unit cells (erf differences), normalised; radius 4 sigma."""
    r = max(int(np.ceil(4 * sigma_cells)), 1)
    e = (np.arange(-r, r + 2) - 0.5) / (np.sqrt(2.0) * sigma_cells)
    k = np.diff(special.erf(e))
    return k / k.sum()


def _disc_kernel(radius_cells: float) -> np.ndarray:
    r = int(np.ceil(radius_cells)) + 1
    sub = 8
    g = (np.arange(-r * sub, (r + 1) * sub) + 0.5) / sub - 0.5
    inside = (g[None, :] ** 2 + g[:, None] ** 2) <= radius_cells ** 2
    k = inside.reshape(2 * r + 1, sub, 2 * r + 1, sub).mean(axis=(1, 3))
    return k / k.sum()


def _sampled_gaussian(img: np.ndarray, sigma_px: float) -> np.ndarray:
    return ndimage.gaussian_filter(img, sigma_px, mode="nearest", truncate=3.0)


_BAYER_GAINS = np.array([0.55, 1.0, 0.75])  # raw R, G, B response to a grey scene (white balance undoes it)


def _bayer_luma(img: np.ndarray) -> np.ndarray:
    """RGGB mosaic of a grey image, bilinear demosaic (OpenCV), white balance, BT.601 luma."""
    import cv2

    h, w = img.shape
    gains = np.empty((h, w))
    gains[0::2, 0::2] = _BAYER_GAINS[0]
    gains[0::2, 1::2] = _BAYER_GAINS[1]
    gains[1::2, 0::2] = _BAYER_GAINS[1]
    gains[1::2, 1::2] = _BAYER_GAINS[2]
    raw = np.clip(np.rint(img * gains * 256.0), 0, 65535).astype(np.uint16)
    # OpenCV names a pattern by the second row's second and third pixels: RGGB from (0, 0) is its "BG"
    bgr = cv2.cvtColor(raw, cv2.COLOR_BayerBG2BGR).astype(np.float64) / 256.0
    b, g, r = bgr[..., 0] / _BAYER_GAINS[2], bgr[..., 1] / _BAYER_GAINS[1], bgr[..., 2] / _BAYER_GAINS[0]
    return 0.299 * r + 0.587 * g + 0.114 * b


def _aperture(model: ImageModel, S: int) -> slice:
    """The cells of a pixel's ``S`` (per axis) that its aperture integrates: the central ``fill_factor``."""
    n = int(round(model.fill_factor * S))
    if n < 1 or (S - n) % 2:
        raise ValueError(f"fill factor {model.fill_factor}: needs a whole, centred number of the {S} cells")
    return slice((S - n) // 2, (S + n) // 2)


def _separable(scene, model: ImageModel) -> bool:
    """The scene is a sum of separable terms and the optics are separable (no defocus disc)."""
    return hasattr(scene, "terms") and model.defocus_radius_px == 0


def _aperture_1d(v: np.ndarray, model: ImageModel, sigma_px: float, S: int) -> np.ndarray:
    """One axis of steps 2-3 on a separable term: Gaussian optics, then the mean over the aperture's cells."""
    if sigma_px > 0:
        v = ndimage.convolve1d(v, _cell_gaussian(sigma_px * S), mode="nearest")
    return v.reshape(-1, S)[:, _aperture(model, S)].mean(axis=1)


@functools.lru_cache(maxsize=16)
def _pixel_matrix(n_px: int, model: ImageModel, sigma_px: float, S: int) -> np.ndarray:
    """(n_px, n_px * S): the weight of each cell in each pixel (Gaussian optics, then the aperture's mean);
    rows renormalised at the image border, as the "nearest" edge mode keeps a uniform field uniform."""
    eye = np.eye(n_px * S)
    if sigma_px > 0:
        eye = ndimage.convolve1d(eye, _cell_gaussian(sigma_px * S), axis=1, mode="constant")
    M = eye.reshape(n_px * S, n_px, S)[:, :, _aperture(model, S)].mean(axis=2).T  # (n_px, n_cells)
    return M / M.sum(axis=1, keepdims=True)


def _oversample(scene, model: ImageModel) -> int:
    """Cells per pixel: 32 for separable scenes and optics (cheap), else 16 - at least 4 cells per blur sigma
    and per aperture; the fine grid then moves an edge by < 4e-4 px (measured against 32 cells)."""
    return 32 if _separable(scene, model) else 16


def _noise_free(scene, model: ImageModel, shape: tuple[int, int], offset_xy_px, S: int | None = None) -> np.ndarray:
    """Steps 1-4 (linear in the scene): float64 frame."""
    S = S or _oversample(scene, model)
    sx, sy = model.blur_sigma_xy_px
    h, w = shape
    if _separable(scene, model):
        const, terms = scene.terms(shape, S, offset_xy_px)
        img = const + sum(c * np.outer(_aperture_1d(vy, model, sy, S), _aperture_1d(vx, model, sx, S))
                          for c, vy, vx in terms)
    elif model.defocus_radius_px == 0:
        # separable optics and aperture: each pixel is a weighted sum of the cells, img = My @ fine @ Mx.T
        img = scene.pixels(shape, S, offset_xy_px, _pixel_matrix(h, model, sy, S), _pixel_matrix(w, model, sx, S))
    else:
        fine = scene.cells(shape, S, offset_xy_px)
        if sx > 0:
            fine = ndimage.convolve1d(fine, _cell_gaussian(sx * S), axis=1, mode="nearest")
        if sy > 0:
            fine = ndimage.convolve1d(fine, _cell_gaussian(sy * S), axis=0, mode="nearest")
        k = _disc_kernel(model.defocus_radius_px * S)
        pad = k.shape[0] // 2
        fine = signal.fftconvolve(np.pad(fine, pad, mode="edge"), k, mode="valid")
        ap = _aperture(model, S)
        img = fine.reshape(h, S, w, S)[:, ap, :, ap].mean(axis=(1, 3))
    if model.discrete_sigma_px > 0:
        img = _sampled_gaussian(img, model.discrete_sigma_px)
    if model.sharpen > 0:
        img = img + model.sharpen * (img - _sampled_gaussian(img, 1.0))
    if model.bayer:
        img = _bayer_luma(img)
    return img


def _encode_h264(frames: np.ndarray, crf: int, fps_hz: float = 60.0) -> np.ndarray:
    """Encode and decode ``frames`` with libx264 (yuv420p, grey chroma), the same bits on every run.

    The frames are padded (edge pixels repeated, right and bottom) to a multiple of 64 px and at least
    128 px per axis, and cropped back after decoding.  The x264 of PyAV's wheels (18.x) encodes some
    small frames differently from run to run, single-threaded too: 96 x 96 and 80 x 80 frames of one
    input gave up to 27 grey levels of difference between runs, while every padded size tried repeats
    bit for bit - the cause of the points' H.264 rows of the PSF benchmark changing by up to 7 %
    between runs.  A camera's frame is larger than the target's region anyway.
    """
    import av

    n, h0, w0 = frames.shape
    h, w = (max(128, -(-v // 64) * 64) for v in (h0, w0))
    frames = np.pad(frames, ((0, 0), (0, h - h0), (0, w - w0)), mode="edge")
    buf = io.BytesIO()
    chroma = np.full((h // 2, w), 128, np.uint8)
    with av.open(buf, "w", format="mp4") as c:
        st = c.add_stream("libx264", rate=Fraction(int(fps_hz)))
        st.width, st.height, st.pix_fmt = w, h, "yuv420p"
        st.options = {"crf": str(int(crf)), "preset": "medium"}
        for k, f in enumerate(frames):
            vf = av.VideoFrame.from_ndarray(np.concatenate([f, chroma]), format="yuv420p")
            vf.pts = k
            for p in st.encode(vf):
                c.mux(p)
        for p in st.encode():
            c.mux(p)
    buf.seek(0)
    with av.open(buf, "r") as c:
        out = np.stack([fr.reformat(format="gray").to_ndarray() for fr in c.decode(video=0)])
    return np.ascontiguousarray(out[:, :h0, :w0])


def render_model(scene, model: ImageModel, shape: tuple[int, int], offsets_xy_px: np.ndarray, *,
                 noise_sigma: float, seed: int = 0, oversample: int | None = None, fps_hz: float = 60.0,
                 clean: np.ndarray | None = None) -> np.ndarray:
    """8-bit frames ``(n, h, w)`` of ``scene`` moved by ``offsets_xy_px[k]`` in frame ``k``.

    ``clean``: the noise-free float frames of steps 1-4, if already rendered (one set serves all noise
    levels)."""
    offsets = np.asarray(offsets_xy_px, float)
    if clean is None:
        clean = np.stack([_noise_free(scene, model, shape, d, oversample) for d in offsets])
    rng = np.random.default_rng(seed)
    frames = np.clip(np.rint(clean + noise_sigma * rng.standard_normal(clean.shape)), 0, 255).astype(np.uint8)
    if model.codec == "jpeg":
        import cv2

        frames = np.stack([cv2.imdecode(cv2.imencode(".jpg", f, [cv2.IMWRITE_JPEG_QUALITY, int(model.quality)])[1],
                                        cv2.IMREAD_GRAYSCALE) for f in frames])
    elif model.codec == "h264":
        frames = _encode_h264(frames, model.quality, fps_hz)
    elif model.codec is not None:
        raise ValueError(f"codec {model.codec!r}: expected None, 'jpeg' or 'h264'")
    return frames


def clean_frames(scene, model: ImageModel, shape: tuple[int, int], offsets_xy_px, *, oversample: int | None = None):
    """The noise-free float frames of steps 1-4 (to pass as ``clean`` to :func:`render_model`)."""
    return np.stack([_noise_free(scene, model, shape, d, oversample) for d in np.asarray(offsets_xy_px, float)])


def model_jacobian(scene, model: ImageModel, shape: tuple[int, int], offset_xy_px, *, oversample: int | None = None,
                   step_px: float = 2e-3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(I, dI/dx, dI/dy)`` of the noise-free frame (steps 1-4) at ``offset_xy_px``, central differences."""
    d = np.asarray(offset_xy_px, float)
    f = lambda e: _noise_free(scene, model, shape, d + e, oversample)  # noqa: E731
    I0 = f(np.zeros(2))
    gx = (f(np.array([step_px, 0.0])) - f(np.array([-step_px, 0.0]))) / (2 * step_px)
    gy = (f(np.array([0.0, step_px])) - f(np.array([0.0, -step_px]))) / (2 * step_px)
    return I0, gx, gy


def large_motion(n: int, fps_hz: float = 60.0) -> np.ndarray:
    """(n, 2) px: a 2-D vibration of 2.6 / 2.1 px amplitude at 0.9 / 1.3 Hz on a slow drift, which visits every
    sub-pixel phase (at most 0.3 px per frame at 60 fps)."""
    t = np.arange(n) / fps_hz
    return np.stack([2.6 * np.sin(2 * np.pi * 0.9 * t + 0.3) + 0.35 * t,
                     2.1 * np.sin(2 * np.pi * 1.3 * t + 1.1) - 0.25 * t], axis=1)


def small_motion(n: int, fps_hz: float = 60.0) -> np.ndarray:
    """(n, 2) px: a 2-D vibration of 0.15 / 0.12 px amplitude at 2.0 / 3.24 Hz (a fraction of a pixel)."""
    t = np.arange(n) / fps_hz
    return np.stack([0.15 * np.sin(2 * np.pi * 2.0 * t + 0.3),
                     0.12 * np.sin(2 * np.pi * 3.236 * t + 1.1)], axis=1)
