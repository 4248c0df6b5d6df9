"""Fusion of a vision displacement with an accelerometer: linear Kalman filter + Rauch-Tung-Striebel smoother.

The camera measures displacement directly but at a low rate (30-60 Hz) and with
white noise of a few hundredths of a millimetre; double-integrated acceleration
is precise at high frequency but drifts without bound (bias, noise).  The two
are complementary: the filter below follows the accelerometer above a crossover
frequency of a few hertz and the camera below it, with the crossover set by the
two noise levels rather than by a hand-tuned filter (compare the band-pass +
frequency-domain double integration of Yang et al., Section 4, which discards
everything below the band, including the rigid motion of the machine).

The model (one axis; SI units):

* state ``x = [p, v, b]``: displacement (m), velocity (m/s) and the residual
  accelerometer bias (m/s^2);
* the measured acceleration is ``a_meas = a + b0 + b + w``, ``b0`` the static
  correction (``initial_bias_m_s2``), ``w`` white noise; ``u = a_meas - b0`` is
  the control input, so ``dp/dt = v``, ``dv/dt = u - b - w``,
  ``db/dt = eta`` (bias random walk);
* vision: ``z = p + e``, ``e`` white with the per-sample variance ``sigma^2``.
"""

from __future__ import annotations

import logging
import math
from array import array
from dataclasses import dataclass, field

import numpy as np

from .._errors import OptivibError

__all__ = ["FusedDisplacement", "fuse_imu_vision", "estimate_accel_noise", "vision_only", "imu_only"]

logger = logging.getLogger(__name__)

#: band of the accelerometer spectrum, as fractions of the Nyquist frequency, in which the noise floor is read
NOISE_BAND_NYQUIST = (0.5, 0.9)
#: candidate bias random walks sqrt(q_b), m/s^3/sqrt(Hz), searched by maximum likelihood when none is given
BIAS_WALK_GRID_M_S3 = tuple(10.0 ** e for e in np.arange(-6.0, -0.99, 0.5))
#: valid vision samples at the start left out of the NIS mean (the state is still being pinned down)
NIS_BURN_IN = 10
#: prior standard deviations of the initial displacement (m) and velocity (m/s): wide, data decide
PRIOR_SIGMA_DISP_M = 1.0
PRIOR_SIGMA_VEL_M_S = 1.0
#: minimum number of valid vision samples inside the IMU time span
MIN_VISION_SAMPLES = 3
#: minimum number of valid IMU samples
MIN_IMU_SAMPLES = 16


def _ro(a, dtype=float) -> np.ndarray:
    arr = np.array(a, dtype=dtype)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class FusedDisplacement:
    """Result of :func:`fuse_imu_vision`.

    Attributes
    ----------
    t_s : (n,) ndarray
        Output times, s (the IMU times, the vision times, or both merged; see ``output``).
    disp_m, sigma_m : (n,) ndarray
        Fused displacement and its standard deviation, m (smoothed, or filtered with ``smoother=False``).
    vel_m_s, sigma_vel_m_s : (n,) ndarray
        Velocity and its standard deviation, m/s.
    bias_m_s2, sigma_bias_m_s2 : (n,) ndarray
        Total accelerometer bias (static correction + estimated residual) and its standard deviation, m/s^2.
    valid : (n,) ndarray of bool
        False outside the time span of the valid IMU samples (no input to integrate; values NaN) and,
        for IMU-time output, at IMU samples that were invalid (there the acceleration was bridged
        linearly from the neighbours; the values are still given).
    t_vis_s : (m,) ndarray
        The vision times as given.
    innovation_m, sigma_innovation_m, nis : (m,) ndarray
        Per vision sample: the filter's innovation ``z - p_predicted`` (m), its predicted standard
        deviation ``sqrt(P_pp + sigma^2)`` and the normalised innovation squared
        ``innovation^2 / sigma_innovation^2``; NaN for samples not used.
    vis_used : (m,) ndarray of bool
        True for the vision samples used as measurements (valid, finite, inside the IMU time span).
    nis_mean : float
        Mean NIS of the used samples after the first ``settings["nis_burn_in"]``; about 1 when the noise
        model (accelerometer noise, bias walk, vision sigma) is consistent with the data.
    nis_interval_95 : (float, float)
        Central 95 % interval of the NIS mean of a consistent filter (``chi2(n)/n``, n samples).
    consistent : bool
        ``nis_mean`` inside ``nis_interval_95``.
    log_likelihood : float
        Gaussian log-likelihood of the used vision innovations.
    settings : dict
        Parameters actually used, how the defaults were obtained, and counts (JSON-serialisable).
    """

    t_s: np.ndarray
    disp_m: np.ndarray
    sigma_m: np.ndarray
    vel_m_s: np.ndarray
    sigma_vel_m_s: np.ndarray
    bias_m_s2: np.ndarray
    sigma_bias_m_s2: np.ndarray
    valid: np.ndarray
    t_vis_s: np.ndarray
    innovation_m: np.ndarray
    sigma_innovation_m: np.ndarray
    nis: np.ndarray
    vis_used: np.ndarray
    nis_mean: float
    nis_interval_95: tuple[float, float]
    consistent: bool
    log_likelihood: float
    settings: dict = field(default_factory=dict)

    def __post_init__(self):
        for name in ("t_s", "disp_m", "sigma_m", "vel_m_s", "sigma_vel_m_s", "bias_m_s2", "sigma_bias_m_s2",
                     "t_vis_s", "innovation_m", "sigma_innovation_m", "nis"):
            object.__setattr__(self, name, _ro(getattr(self, name)))
        for name in ("valid", "vis_used"):
            object.__setattr__(self, name, _ro(getattr(self, name), bool))
        object.__setattr__(self, "nis_interval_95", tuple(float(v) for v in self.nis_interval_95))

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


# ---------------------------------------------------------------------------
# input checks
# ---------------------------------------------------------------------------

def _vector(a, name: str) -> np.ndarray:
    try:
        arr = np.asarray(a, dtype=float)
    except (TypeError, ValueError):
        raise OptivibError(f"{name}: expected an array of numbers") from None
    if arr.ndim != 1:
        raise OptivibError(f"{name}: expected a 1-D array, got shape {arr.shape}")
    return arr


def _times(a, name: str) -> np.ndarray:
    t = _vector(a, name)
    if t.size == 0:
        raise OptivibError(f"{name}: expected at least one sample, got an empty array")
    if not np.isfinite(t).all():
        raise OptivibError(f"{name}: expected finite times, sample {int(np.flatnonzero(~np.isfinite(t))[0])} "
                           "is not")
    d = np.diff(t)
    if (d <= 0).any():
        i = int(np.flatnonzero(d <= 0)[0])
        raise OptivibError(f"{name}: expected strictly increasing times, t[{i + 1}] = {t[i + 1]:.9g} s "
                           f"<= t[{i}] = {t[i]:.9g} s")
    return t


def _mask(a, n: int, name: str) -> np.ndarray:
    if a is None:
        return np.ones(n, bool)
    m = np.asarray(a)
    if m.shape != (n,):
        raise OptivibError(f"{name}: expected {n} flags (one per sample), got shape {m.shape}")
    return m.astype(bool)


def _same_length(a: np.ndarray, name: str, n: int, ref: str) -> None:
    if a.shape != (n,):
        raise OptivibError(f"{name}: expected {n} samples (as {ref}), got {a.shape[0]}")


def _nonneg(value, name: str, unit: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise OptivibError(f"{name} {value!r}: expected a number >= 0 in {unit}") from None
    if not (math.isfinite(v) and v >= 0):
        raise OptivibError(f"{name} {value!r}: expected a number >= 0 in {unit}")
    return v


# ---------------------------------------------------------------------------
# default accelerometer noise
# ---------------------------------------------------------------------------

def estimate_accel_noise(t_s, acc_m_s2, *, valid=None, band_nyquist=NOISE_BAND_NYQUIST) -> float:
    """White-noise standard deviation of one accelerometer sample, m/s^2, read off the record's spectrum.

    The one-sided Welch PSD ``S(f)`` (Hann window, segments of 1024 samples or
    ``n/8``, linear detrend per segment) is taken on the median sampling interval;
    its *median* over ``band_nyquist`` (default 0.5 to 0.9 times the Nyquist
    frequency, where a structure's vibration and rigid motion carry no energy)
    is the white-noise floor, and ``sigma = sqrt(S * fs / 2)``.  The median
    ignores a few narrow lines (a pump, a motor) in that band.

    Parameters
    ----------
    t_s : (n,) array_like
        Sample times, s, strictly increasing.
    acc_m_s2 : (n,) array_like
        Acceleration, m/s^2 (any static offset is irrelevant).
    valid : (n,) array_like of bool, optional
        False for samples to ignore; they (and non-finite values) are bridged by linear interpolation.
    band_nyquist : (float, float)
        Band of the noise floor as fractions of the Nyquist frequency.

    Returns
    -------
    float
        Standard deviation of the white noise of one sample, m/s^2.  The noise
        density is ``sigma / sqrt(fs / 2)`` in m/s^2/sqrt(Hz).

    Notes
    -----
    If the signal has real content in the band (impacts, a high mode) the
    estimate is high, which makes the fusion lean more on the camera
    (conservative).  If the accelerometer's own low-pass is below 0.5 x
    Nyquist the floor is read on its roll-off and the estimate is low; give
    the noise explicitly then (from the data sheet: density x sqrt(fs / 2)).

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> t = np.arange(20000) / 500.0
    >>> a = 3.0 * np.sin(2 * np.pi * 4.0 * t) + rng.normal(0.0, 0.02, t.size)
    >>> round(estimate_accel_noise(t, a), 3)
    0.02
    """
    from scipy.signal import welch

    t = _times(t_s, "t_s")
    a = _vector(acc_m_s2, "acc_m_s2")
    _same_length(a, "acc_m_s2", t.size, "t_s")
    ok = _mask(valid, t.size, "valid") & np.isfinite(a)
    if ok.sum() < MIN_IMU_SAMPLES:
        raise OptivibError(f"acc_m_s2: expected at least {MIN_IMU_SAMPLES} valid samples to estimate the noise, "
                           f"got {int(ok.sum())}")
    lo, hi = band_nyquist
    if not 0 < lo < hi <= 1:
        raise OptivibError(f"band_nyquist {band_nyquist!r}: expected 0 < low < high <= 1")
    t_ok, a_ok = t[ok], a[ok]
    dt = float(np.median(np.diff(t_ok)))
    fs = 1.0 / dt
    grid = np.arange(t_ok[0], t_ok[-1] + 0.5 * dt, dt)
    x = np.interp(grid, t_ok, a_ok)
    nperseg = int(min(1024, max(32, x.size // 8)))
    f, s = welch(x, fs=fs, window="hann", nperseg=nperseg, detrend="linear", scaling="density")
    nyq = fs / 2
    sel = (f >= lo * nyq) & (f <= hi * nyq)
    if sel.sum() < 3:
        raise OptivibError(f"acc_m_s2: record too short ({x.size} samples) to read the noise floor")
    return float(math.sqrt(float(np.median(s[sel])) * fs / 2.0))


# ---------------------------------------------------------------------------
# Kalman filter and smoother on the merged event stream
# ---------------------------------------------------------------------------

def _curvature_corrected(t: np.ndarray, a: np.ndarray, max_gap: float = 1.5) -> np.ndarray:
    """``a_k - h_- h_+ a''_k / 12``: samples whose linear interpolant integrates like the sampled signal does
    (:func:`fuse_imu_vision`, Notes), to fourth order in ``2 pi f dt``.

    ``a''_k`` is the second divided difference on the spacings ``h_- = t_k - t_{k-1}``, ``h_+ = t_{k+1} - t_k``;
    the first and last samples and those next to a gap wider than ``max_gap`` median spacings are kept.

    >>> t = np.arange(6) * 0.1
    >>> a = 2 + 3 * t + 4 * t ** 2  # a'' = 8, h = 0.1: each inner sample lowered by 0.01 * 8 / 12
    >>> np.allclose(_curvature_corrected(t, a)[1:-1], a[1:-1] - 0.01 * 8 / 12)
    True
    """
    out = np.array(a, dtype=float)
    if a.size < 3:
        return out
    h = np.diff(t)
    hm, hp = h[:-1], h[1:]
    d2 = 2.0 * ((a[2:] - a[1:-1]) / hp - (a[1:-1] - a[:-2]) / hm) / (hm + hp)
    regular = np.maximum(hm, hp) <= max_gap * float(np.median(h))
    out[1:-1] -= np.where(regular, hm * hp * d2 / 12.0, 0.0)
    return out


def _forward(t, u, z, r, qa, qb, x0, p0, store: bool):
    """Kalman filter over the nodes ``t`` (input ``u`` linear between nodes, measurement ``z`` where finite).

    Returns log-likelihood, (innovation, S) per node, and with ``store`` the
    predicted and filtered means and covariances (6 unique entries each).
    """
    n = len(t)
    p, v, b = x0
    p11, p12, p13, p22, p23, p33 = p0
    loglik = 0.0
    innov = [math.nan] * n
    s_inn = [math.nan] * n
    if store:  # flat, compact storage (8 bytes per number): long records hold millions of values
        xp, pp, xf, pf = (array("d") for _ in range(4))
    log2pi = math.log(2 * math.pi)
    t_prev = t[0]
    u_prev = u[0]
    for i in range(n):
        ti = t[i]
        ui = u[i]
        if i:
            dt = ti - t_prev
            dt2 = dt * dt
            dt3 = dt2 * dt
            c = -0.5 * dt2
            # mean: exact for an acceleration input linear in time over the step and a constant bias
            p = p + v * dt + dt2 * (2.0 * u_prev + ui) / 6.0 + c * b
            v = v + 0.5 * dt * (u_prev + ui) - dt * b
            # covariance F P F^T + Q, F = [[1, dt, -dt^2/2], [0, 1, -dt], [0, 0, 1]]
            a1 = p11 + dt * p12 + c * p13
            a2 = p12 + dt * p22 + c * p23
            a3 = p13 + dt * p23 + c * p33
            b2 = p22 - dt * p23
            b3 = p23 - dt * p33
            p11 = a1 + dt * a2 + c * a3 + qa * dt3 / 3.0 + qb * dt3 * dt2 / 20.0
            p12 = a2 - dt * a3 + qa * dt2 / 2.0 + qb * dt2 * dt2 / 8.0
            p13 = a3 - qb * dt3 / 6.0
            p22 = b2 - dt * b3 + qa * dt + qb * dt3 / 3.0
            p23 = b3 - qb * dt2 / 2.0
            p33 = p33 + qb * dt
        if store:
            xp.extend((p, v, b))
            pp.extend((p11, p12, p13, p22, p23, p33))
        zi = z[i]
        if zi == zi:  # not NaN: a vision measurement at this node
            ri = r[i]
            s = p11 + ri
            y = zi - p
            innov[i] = y
            s_inn[i] = s
            loglik -= 0.5 * (log2pi + math.log(s) + y * y / s)
            k1 = p11 / s
            k2 = p12 / s
            k3 = p13 / s
            p += k1 * y
            v += k2 * y
            b += k3 * y
            # P - K S K^T, written without cancellation in the first row (H = [1, 0, 0])
            p22 -= p12 * k2
            p23 -= p12 * k3
            p33 -= p13 * k3
            f = ri / s
            p11 *= f
            p12 *= f
            p13 *= f
        if store:
            xf.extend((p, v, b))
            pf.extend((p11, p12, p13, p22, p23, p33))
        t_prev = ti
        u_prev = ui
    if store:
        return loglik, innov, s_inn, tuple(np.frombuffer(a, dtype=float).reshape(n, -1) for a in (xp, pp, xf, pf))
    return loglik, innov, s_inn, None


def _full(p6: np.ndarray) -> np.ndarray:
    """(n, 6) unique entries -> (n, 3, 3) symmetric matrices."""
    p11, p12, p13, p22, p23, p33 = p6.T
    return np.stack([np.stack([p11, p12, p13], -1), np.stack([p12, p22, p23], -1),
                     np.stack([p13, p23, p33], -1)], -2)


def _smoother_gains(t, pp, pf, block: int = 65536) -> np.ndarray:
    """RTS gains ``C_k = Pf_k F_{k+1}^T Pp_{k+1}^-1`` (row-major, (n-1, 9)); data-independent, so batched.

    Solved as ``C_k^T = Pp_{k+1}^-1 (F_{k+1} Pf_k)`` on the diagonally rescaled ``Pp`` (its entries span
    many decades), in blocks to bound the memory.
    """
    n = len(t)
    out = np.empty((n - 1, 9))
    dt_all = np.diff(np.asarray(t, float))
    for lo in range(0, n - 1, block):
        hi = min(n - 1, lo + block)
        dt = dt_all[lo:hi]
        f = np.zeros((hi - lo, 3, 3))
        f[:, 0, 0] = f[:, 1, 1] = f[:, 2, 2] = 1.0
        f[:, 0, 1] = dt
        f[:, 0, 2] = -0.5 * dt * dt
        f[:, 1, 2] = -dt
        pf3 = _full(pf[lo:hi])
        pp3 = _full(pp[lo + 1:hi + 1])
        d = np.sqrt(np.einsum("nii->ni", pp3))
        scaled = pp3 / (d[:, :, None] * d[:, None, :])
        rhs = (f @ pf3) / d[:, :, None]
        ct = np.linalg.solve(scaled, rhs) / d[:, :, None]
        out[lo:hi] = np.transpose(ct, (0, 2, 1)).reshape(hi - lo, 9)
    return out


def _smooth(t, xp, pp, xf, pf):
    """Rauch-Tung-Striebel smoother: means (n, 3) and covariances (n, 6) given all measurements."""
    n = len(t)
    cg = array("d", _smoother_gains(t, pp, pf).tobytes())
    xp_a, pp_a, xf_a, pf_a = (array("d", a.tobytes()) for a in (xp, pp, xf, pf))
    xs = array("d", xf_a)   # filled backwards; the last node is the filter's
    ps = array("d", pf_a)
    sp, sv, sb = xf_a[3 * n - 3:3 * n]
    s11, s12, s13, s22, s23, s33 = pf_a[6 * n - 6:6 * n]
    for k in range(n - 2, -1, -1):
        c11, c12, c13, c21, c22, c23, c31, c32, c33 = cg[9 * k:9 * k + 9]
        q1, q2, q3 = xp_a[3 * k + 3:3 * k + 6]
        e1, e2, e3 = sp - q1, sv - q2, sb - q3
        f1, f2, f3 = xf_a[3 * k:3 * k + 3]
        sp = f1 + c11 * e1 + c12 * e2 + c13 * e3
        sv = f2 + c21 * e1 + c22 * e2 + c23 * e3
        sb = f3 + c31 * e1 + c32 * e2 + c33 * e3
        o11, o12, o13, o22, o23, o33 = pp_a[6 * k + 6:6 * k + 12]
        d11, d12, d13, d22, d23, d33 = s11 - o11, s12 - o12, s13 - o13, s22 - o22, s23 - o23, s33 - o33
        # Ps_k = Pf_k + C D C^T with D = Ps_{k+1} - Pp_{k+1}; M = C D
        m11 = c11 * d11 + c12 * d12 + c13 * d13
        m12 = c11 * d12 + c12 * d22 + c13 * d23
        m13 = c11 * d13 + c12 * d23 + c13 * d33
        m21 = c21 * d11 + c22 * d12 + c23 * d13
        m22 = c21 * d12 + c22 * d22 + c23 * d23
        m23 = c21 * d13 + c22 * d23 + c23 * d33
        m31 = c31 * d11 + c32 * d12 + c33 * d13
        m32 = c31 * d12 + c32 * d22 + c33 * d23
        m33 = c31 * d13 + c32 * d23 + c33 * d33
        g11, g12, g13, g22, g23, g33 = pf_a[6 * k:6 * k + 6]
        s11 = g11 + m11 * c11 + m12 * c12 + m13 * c13
        s12 = g12 + m11 * c21 + m12 * c22 + m13 * c23
        s13 = g13 + m11 * c31 + m12 * c32 + m13 * c33
        s22 = g22 + m21 * c21 + m22 * c22 + m23 * c23
        s23 = g23 + m21 * c31 + m22 * c32 + m23 * c33
        s33 = g33 + m31 * c31 + m32 * c32 + m33 * c33
        xs[3 * k:3 * k + 3] = array("d", (sp, sv, sb))
        ps[6 * k:6 * k + 6] = array("d", (s11, s12, s13, s22, s23, s33))
    return (np.frombuffer(xs, dtype=float).reshape(n, 3).copy(),
            np.frombuffer(ps, dtype=float).reshape(n, 6).copy())


def _merge_nodes(t_imu_span: np.ndarray, t_vis_span: np.ndarray, tol: float):
    """Sorted node times and the node index of every IMU and vision time (equal within ``tol``: one node)."""
    t_all = np.concatenate([t_imu_span, t_vis_span])
    order = np.argsort(t_all, kind="stable")
    ts = t_all[order]
    new = np.ones(ts.size, bool)
    new[1:] = np.diff(ts) > tol
    node_of_sorted = np.cumsum(new) - 1
    node_of = np.empty(ts.size, int)
    node_of[order] = node_of_sorted
    nodes = ts[new]
    return nodes, node_of[:t_imu_span.size], node_of[t_imu_span.size:]


# ---------------------------------------------------------------------------
# public entry point
# ---------------------------------------------------------------------------

def _checked_inputs(t_imu_s, acc_m_s2, t_vis_s, disp_m, sigma_m, imu_valid, vis_valid, initial_bias_sigma_m_s2,
                    output):
    """The arrays of :func:`fuse_imu_vision` checked (its Raises): ``t_imu, acc, imu_ok, t_vis, z, sigma, vis_ok,
    sigma0``, the masks with non-finite samples removed."""
    if output not in ("imu", "vision", "all"):
        raise OptivibError(f"output {output!r}: expected 'imu', 'vision' or 'all'")
    t_imu = _times(t_imu_s, "t_imu_s")
    acc = _vector(acc_m_s2, "acc_m_s2")
    _same_length(acc, "acc_m_s2", t_imu.size, "t_imu_s")
    t_vis = _times(t_vis_s, "t_vis_s")
    z_all = _vector(disp_m, "disp_m")
    _same_length(z_all, "disp_m", t_vis.size, "t_vis_s")
    sig = np.asarray(sigma_m, dtype=float) if np.ndim(sigma_m) else np.full(t_vis.size, float(sigma_m))
    sig = _vector(sig, "sigma_m")
    _same_length(sig, "sigma_m", t_vis.size, "t_vis_s")
    imu_ok = _mask(imu_valid, t_imu.size, "imu_valid") & np.isfinite(acc)
    vis_ok = _mask(vis_valid, t_vis.size, "vis_valid") & np.isfinite(z_all) & np.isfinite(sig)
    bad_sigma = vis_ok & ~(sig > 0)
    if bad_sigma.any():
        i = int(np.flatnonzero(bad_sigma)[0])
        raise OptivibError(f"sigma_m[{i}] = {sig[i]:g}: expected a standard deviation > 0 m for a valid sample")
    if imu_ok.sum() < MIN_IMU_SAMPLES:
        raise OptivibError(f"acc_m_s2: expected at least {MIN_IMU_SAMPLES} valid samples, got {int(imu_ok.sum())}")
    sigma0 = _nonneg(initial_bias_sigma_m_s2, "initial_bias_sigma_m_s2", "m/s^2")
    if sigma0 == 0:
        raise OptivibError("initial_bias_sigma_m_s2 0: expected a standard deviation > 0 m/s^2")
    return t_imu, acc, imu_ok, t_vis, z_all, sig, vis_ok, sigma0


def _static_correction(t_in: np.ndarray, a_in: np.ndarray, initial_bias_m_s2) -> tuple[float, str]:
    """``initial_bias_m_s2`` of :func:`fuse_imu_vision` as a number, and where it came from."""
    if isinstance(initial_bias_m_s2, str):
        if initial_bias_m_s2 != "mean":
            raise OptivibError(f"initial_bias_m_s2 {initial_bias_m_s2!r}: expected a number in m/s^2 or 'mean'")
        # time-weighted mean (trapezoid) so irregular sampling does not bias it
        b0 = float(np.sum(0.5 * (a_in[1:] + a_in[:-1]) * np.diff(t_in)) / (t_in[-1] - t_in[0]))
        b0_source = "mean of the record"
    else:
        try:
            b0 = float(initial_bias_m_s2)
        except (TypeError, ValueError):
            raise OptivibError(f"initial_bias_m_s2 {initial_bias_m_s2!r}: expected a number in m/s^2 or 'mean'") \
                from None
        if not math.isfinite(b0):
            raise OptivibError(f"initial_bias_m_s2 {initial_bias_m_s2!r}: expected a finite number in m/s^2")
        b0_source = "given"
    return b0, b0_source


def _nis_check(nis_used: np.ndarray) -> tuple[float, tuple[float, float], int]:
    """Mean NIS of the used vision samples after the burn-in, its 95 % interval (chi2(n)/n), the burn-in."""
    from scipy.stats import chi2

    burn_in = NIS_BURN_IN if nis_used.size > NIS_BURN_IN + 1 else 0
    tail = nis_used[burn_in:]
    lo, hi = (float(v) / tail.size for v in chi2.ppf([0.025, 0.975], tail.size))
    return float(np.mean(tail)), (lo, hi), burn_in


def _at_output_times(output, xs, sd, b0, nodes, t_imu, imu_node, imu_in_span, imu_ok, t_vis, vis_node,
                     in_span_vis):
    """The smoothed states ``xs`` and their standard deviations ``sd`` (per node) at the output times of
    :func:`fuse_imu_vision`: ``(t_out, values, valid)``, the bias with the static correction ``b0`` added."""
    def pick(node_index, out_n, where):
        out = {k: np.full(out_n, np.nan) for k in ("p", "v", "b", "sp", "sv", "sb")}
        for key, col in (("p", xs[:, 0]), ("v", xs[:, 1]), ("b", xs[:, 2]),
                         ("sp", sd[:, 0]), ("sv", sd[:, 1]), ("sb", sd[:, 2])):
            out[key][where] = col[node_index]
        out["b"][where] += b0
        return out

    if output == "imu":
        t_out = t_imu
        vals = pick(imu_node, t_imu.size, imu_in_span)
        valid_out = imu_in_span & imu_ok
    elif output == "vision":
        t_out = t_vis
        vals = pick(vis_node, t_vis.size, in_span_vis)
        valid_out = in_span_vis.copy()
    else:
        t_out = nodes
        vals = pick(np.arange(nodes.size), nodes.size, np.ones(nodes.size, bool))
        valid_out = np.ones(nodes.size, bool)
        invalid_imu_nodes = imu_node[~imu_ok[imu_in_span]]
        valid_out[invalid_imu_nodes] = False
    return t_out, vals, valid_out


def fuse_imu_vision(t_imu_s, acc_m_s2, t_vis_s, disp_m, sigma_m, *, accel_noise_m_s2=None,
                    bias_random_walk_m_s3=None, vis_valid=None, imu_valid=None, smoother=True,
                    initial_bias_m_s2=0.0, initial_bias_sigma_m_s2=1.0, output="imu") -> FusedDisplacement:
    r"""Fuse a vision displacement with an accelerometer along the same axis (Kalman filter + RTS smoother).

    State ``x = [p, v, b]`` (displacement m, velocity m/s, residual accelerometer
    bias m/s^2).  The acceleration ``u = acc - initial_bias`` is the control
    input at the IMU rate, the vision displacement the measurement at its own
    times.  IMU and vision times form one time-ordered stream of nodes; a vision
    sample between two IMU samples is a node of its own, reached by predicting
    with the acceleration interpolated to its time.  After the forward pass a
    Rauch-Tung-Striebel smoother gives the estimate conditioned on the whole
    record (``smoother=False``: the causal filter estimate).

    Parameters
    ----------
    t_imu_s : (n,) array_like
        IMU sample times, s, strictly increasing (the time base of the output).
    acc_m_s2 : (n,) array_like
        Measured acceleration along the axis, m/s^2, with gravity and any static
        offset either removed or given as ``initial_bias_m_s2`` (e.g. the mean
        specific force of :func:`optivib.sensors.static_interval`).  If the IMU
        rotates with the machine, rotate it into the world frame first
        (:func:`optivib.sensors.rotate_to_world`): the filter is one-axis.
    t_vis_s : (m,) array_like
        Vision sample times on the IMU clock, s, strictly increasing.
    disp_m : (m,) array_like
        Vision displacement along the *same world axis* as the accelerometer axis, m.
    sigma_m : (m,) array_like or float
        Standard deviation of each vision sample, m (its variance ``sigma^2`` is the
        measurement variance); > 0 for every valid sample.
    accel_noise_m_s2 : float, optional
        Standard deviation of the white noise of one acceleration sample, m/s^2.
        Default: :func:`estimate_accel_noise` (the spectrum's floor between 0.5
        and 0.9 times the Nyquist frequency).
    bias_random_walk_m_s3 : float, optional
        Bias random walk ``sqrt(q_b)`` in m/s^3/sqrt(Hz): in T seconds the bias
        wanders by about ``bias_random_walk_m_s3 * sqrt(T)`` m/s^2.  It also
        absorbs slow model errors such as gravity leaking into a tilting axis.
        Default: the maximum-likelihood value (vision innovations) on the grid
        1e-6 ... 1e-1 in half-decade steps, refined by a parabola in log10.
    vis_valid : (m,) array_like of bool, optional
        False for vision samples to skip; non-finite ``disp_m`` or ``sigma_m`` are skipped too.
    imu_valid : (n,) array_like of bool, optional
        False for IMU samples to ignore (as are non-finite accelerations): the input
        is bridged linearly across them and they are flagged in ``valid``.  The
        model does not know that a bridged vibration is not noise: across a long
        IMU gap the sigma is optimistic.
    smoother : bool, default True
        Run the RTS smoother (offline, best estimate); False: filter output only.
    initial_bias_m_s2 : float or "mean", default 0.0
        Static correction subtracted from the acceleration (gravity component,
        sensor offset); ``"mean"``: the mean acceleration of the record (right
        when the machine starts and ends at rest).  The filter estimates the rest.
    initial_bias_sigma_m_s2 : float, default 1.0
        Prior standard deviation of the residual bias, m/s^2.
    output : {"imu", "vision", "all"}, default "imu"
        Output times: the IMU times, the vision times, or all nodes merged.

    Returns
    -------
    FusedDisplacement
        Displacement, velocity and bias with standard deviations at the output
        times; the vision innovations and their NIS; the consistency check.

    Raises
    ------
    OptivibError
        Shapes that do not match, non-monotonic or empty times, fewer than
        16 valid IMU samples or fewer than 3 valid vision samples inside
        the IMU time span, a non-positive sigma, negative noise parameters,
        an unknown ``output``.

    Notes
    -----
    *Discretisation.* Over a step ``dt`` from node ``k`` to ``k+1`` the bias is
    constant and the input linear between ``u_k`` and ``u_{k+1}`` (the
    constant-acceleration model evaluated with the linear interpolant; a zero-order
    hold of ``u_k`` would delay the integrated displacement by ``dt/2``, 9 % of a
    15 Hz vibration's amplitude at 500 Hz).  Exactly,

    .. math::

        F = \begin{bmatrix} 1 & dt & -dt^2/2 \\ 0 & 1 & -dt \\ 0 & 0 & 1 \end{bmatrix},\quad
        x_{k+1} = F x_k + \begin{bmatrix} dt^2 (2 u_k + u_{k+1}) / 6 \\ dt (u_k + u_{k+1}) / 2 \\ 0 \end{bmatrix}.

    *Curvature between samples.* The linear interpolant of a sampled tone of
    frequency ``f`` integrates to an amplitude low by about ``(2 pi f dt)^2 / 12``
    (0.3 % at 15 Hz, 1.2 % at 30 Hz for 500 Hz sampling): on a boom vibrating by
    1 mm that is micrometres, as much as a good camera's noise, and the
    innovations show it as a NIS well above 1.  So the samples are first
    corrected for the curvature the interpolant misses (the Euler-Maclaurin
    term of the trapezoid rule): ``u_k - h_- h_+ u''_k / 12`` with ``u''_k`` the
    three-point second difference on the local spacings ``h_-``, ``h_+``
    (:func:`_curvature_corrected`; left as sampled at the record's ends and next
    to gaps wider than 1.5 median intervals).  For a tone this is
    ``u (1 + sin^2(pi f dt) / 3)``, and the residual gain error is of fourth
    order: 0.02 % at 30 Hz for 500 Hz sampling.  Linear and quadratic
    accelerations are unchanged and integrated exactly.  The correction raises
    the white noise of the samples by at most a third, at the Nyquist frequency,
    where the double integration suppresses it ``(2 pi f)^2``-fold.

    *Process noise.* With the continuous model ``dx/dt = A x + B u + G n``,
    ``A = [[0,1,0],[0,0,-1],[0,0,0]]``, noise ``n = [w, eta]`` on velocity
    (``G`` column ``[0,-1,0]``) and bias (``[0,0,1]``) with two-sided spectral
    densities ``q_a`` (m^2/s^3) and ``q_b`` (m^2/s^5),
    ``Q = int_0^dt e^{A s} G diag(q_a, q_b) G^T e^{A^T s} ds`` with
    ``e^{A s} = F(s)``:

    .. math::

        Q = q_a \begin{bmatrix} dt^3/3 & dt^2/2 & 0 \\ dt^2/2 & dt & 0 \\ 0 & 0 & 0 \end{bmatrix}
          + q_b \begin{bmatrix} dt^5/20 & dt^4/8 & -dt^3/6 \\ dt^4/8 & dt^3/3 & -dt^2/2 \\
                                -dt^3/6 & -dt^2/2 & dt \end{bmatrix}.

    Sampled white noise of standard deviation ``sigma_a`` at the interval
    ``dt_imu`` (median) has the density ``q_a = sigma_a^2 dt_imu``;
    ``q_b = bias_random_walk_m_s3^2``.  (The correlation between consecutive
    steps that the linear interpolation of sampled noise brings is neglected;
    it does not change the long-run velocity random walk ``q_a T``.)

    *Prior.* ``p`` = first valid vision displacement +- 1 m, ``v = 0`` +- 1 m/s,
    ``b = 0`` +- ``initial_bias_sigma_m_s2``: wide, so the data decide.

    *Consistency.* For a filter whose noise model matches the data, the
    innovations are independent with variance ``S``; the mean NIS of n of them is
    ``chi2(n)/n`` (mean 1).  The first 10 used vision samples are left out
    (the prior still matters there).  NIS much above 1: the vision sigma, the
    accelerometer noise or the bias walk is too small, or the axes / time offset
    do not match; below 1: noise overstated.

    Vision samples outside the time span of the valid IMU samples cannot be
    reached and are not used (counted in ``settings``).
    """
    t_imu, acc, imu_ok, t_vis, z_all, sig, vis_ok, sigma0 = _checked_inputs(
        t_imu_s, acc_m_s2, t_vis_s, disp_m, sigma_m, imu_valid, vis_valid, initial_bias_sigma_m_s2, output)

    t_in, a_in = t_imu[imu_ok], acc[imu_ok]
    b0, b0_source = _static_correction(t_in, a_in, initial_bias_m_s2)
    dt_imu = float(np.median(np.diff(t_in)))
    span = (float(t_in[0]), float(t_in[-1]))
    in_span_vis = (t_vis >= span[0]) & (t_vis <= span[1])
    used = vis_ok & in_span_vis
    n_outside = int((vis_ok & ~in_span_vis).sum())
    if used.sum() < MIN_VISION_SAMPLES:
        raise OptivibError(f"disp_m: expected at least {MIN_VISION_SAMPLES} valid vision samples inside the IMU "
                           f"time span {span[0]:.6g} to {span[1]:.6g} s, got {int(used.sum())} "
                           f"({int(vis_ok.sum())} valid in all; check the time offset)")
    if n_outside:
        logger.info("%d valid vision samples outside the IMU time span %.6g to %.6g s are not used",
                    n_outside, *span)

    if accel_noise_m_s2 is None:
        sigma_a = estimate_accel_noise(t_in, a_in)
        noise_source = (f"estimated: median Welch PSD between {NOISE_BAND_NYQUIST[0]:g} and "
                        f"{NOISE_BAND_NYQUIST[1]:g} x Nyquist")
    else:
        sigma_a = _nonneg(accel_noise_m_s2, "accel_noise_m_s2", "m/s^2")
        noise_source = "given"
    qa = sigma_a ** 2 * dt_imu

    # nodes: IMU times in the span + vision times in the span (all of them, so that output="vision" works)
    imu_in_span = (t_imu >= span[0]) & (t_imu <= span[1])
    nodes, imu_node, vis_node = _merge_nodes(t_imu[imu_in_span], t_vis[in_span_vis], tol=1e-6 * dt_imu)
    u = np.interp(nodes, t_in, _curvature_corrected(t_in, a_in)) - b0
    z = np.full(nodes.size, np.nan)
    r = np.full(nodes.size, np.nan)
    vis_idx_span = np.flatnonzero(in_span_vis)
    use_span = used[in_span_vis]
    z[vis_node[use_span]] = z_all[vis_idx_span[use_span]]
    r[vis_node[use_span]] = sig[vis_idx_span[use_span]] ** 2
    first = int(np.flatnonzero(used)[0])
    x0 = (float(z_all[first]), 0.0, 0.0)
    p0 = (PRIOR_SIGMA_DISP_M ** 2, 0.0, 0.0, PRIOR_SIGMA_VEL_M_S ** 2, 0.0, sigma0 ** 2)
    t_l, u_l, z_l, r_l = nodes.tolist(), u.tolist(), z.tolist(), r.tolist()

    grid_record = None
    if bias_random_walk_m_s3 is None:
        walk, grid_record = _max_likelihood_walk(t_l, u_l, z_l, r_l, qa, x0, p0)
        walk_source = "maximum likelihood of the vision innovations"
    else:
        walk = _nonneg(bias_random_walk_m_s3, "bias_random_walk_m_s3", "m/s^3/sqrt(Hz)")
        walk_source = "given"
    qb = walk ** 2

    loglik, innov, s_inn, (xp, pp, xf, pf) = _forward(t_l, u_l, z_l, r_l, qa, qb, x0, p0, store=True)
    if smoother and nodes.size > 1:
        xs, ps = _smooth(nodes, xp, pp, xf, pf)
    else:
        xs, ps = xf, pf
    sd = np.sqrt(np.maximum(ps[:, [0, 3, 5]], 0.0))

    innov = np.asarray(innov)
    s_inn = np.asarray(s_inn)
    innovation = np.full(t_vis.size, np.nan)
    sigma_innov = np.full(t_vis.size, np.nan)
    innovation[vis_idx_span[use_span]] = innov[vis_node[use_span]]
    sigma_innov[vis_idx_span[use_span]] = np.sqrt(s_inn[vis_node[use_span]])
    nis = innovation ** 2 / sigma_innov ** 2
    nis_mean, (lo, hi), burn_in = _nis_check(nis[used])
    consistent = bool(lo <= nis_mean <= hi)

    t_out, vals, valid_out = _at_output_times(output, xs, sd, b0, nodes, t_imu, imu_node, imu_in_span,
                                              imu_ok, t_vis, vis_node, in_span_vis)

    settings = {
        "accel_noise_m_s2": sigma_a,
        "accel_noise_density_m_s2_per_sqrt_hz": sigma_a * math.sqrt(2 * dt_imu),
        "accel_noise_source": noise_source,
        "bias_random_walk_m_s3": walk,
        "bias_random_walk_source": walk_source,
        "bias_random_walk_grid": grid_record,
        "q_a_m2_s3": qa,
        "q_b_m2_s5": qb,
        "initial_bias_m_s2": b0,
        "initial_bias_source": b0_source,
        "initial_bias_sigma_m_s2": sigma0,
        "prior_sigma_disp_m": PRIOR_SIGMA_DISP_M,
        "prior_sigma_vel_m_s": PRIOR_SIGMA_VEL_M_S,
        "smoother": bool(smoother),
        "output": output,
        "input_hold": "linear between curvature-corrected samples",
        "dt_imu_s": dt_imu,
        "fs_imu_hz": 1.0 / dt_imu,
        "imu_span_s": list(span),
        "n_imu": int(t_imu.size),
        "n_imu_invalid": int((~imu_ok).sum()),
        "n_vision": int(t_vis.size),
        "n_vision_valid": int(vis_ok.sum()),
        "n_vision_used": int(used.sum()),
        "n_vision_outside_imu_span": n_outside,
        "n_nodes": int(nodes.size),
        "nis_burn_in": burn_in,
        "nis_mean": nis_mean,
        "nis_interval_95": [lo, hi],
        "consistent": consistent,
        "log_likelihood": loglik,
    }
    if not consistent:
        logger.warning("fusion: mean NIS %.3g outside its 95 %% interval %.3g to %.3g: the noise model does not "
                       "match the data (vision sigma, accelerometer noise, bias walk, axis or time offset)",
                       nis_mean, lo, hi)
    return FusedDisplacement(
        t_s=t_out, disp_m=vals["p"], sigma_m=vals["sp"], vel_m_s=vals["v"], sigma_vel_m_s=vals["sv"],
        bias_m_s2=vals["b"], sigma_bias_m_s2=vals["sb"], valid=valid_out, t_vis_s=t_vis,
        innovation_m=innovation, sigma_innovation_m=sigma_innov, nis=nis, vis_used=used,
        nis_mean=nis_mean, nis_interval_95=(lo, hi), consistent=consistent, log_likelihood=loglik,
        settings=settings)


def _max_likelihood_walk(t, u, z, r, qa, x0, p0):
    """Bias random walk maximising the vision-innovation likelihood: grid, then a parabola in log10."""
    grid = list(BIAS_WALK_GRID_M_S3)
    ll = [_forward(t, u, z, r, qa, w * w, x0, p0, store=False)[0] for w in grid]
    i = int(np.argmax(ll))
    lg = np.log10(grid)
    best = grid[i]
    if 0 < i < len(grid) - 1:
        y0, y1, y2 = ll[i - 1], ll[i], ll[i + 1]
        den = y0 - 2 * y1 + y2
        if den < 0:
            step = lg[i + 1] - lg[i]
            off = 0.5 * (y0 - y2) / den * step
            cand = 10.0 ** (lg[i] + max(-step, min(step, off)))
            ll_c = _forward(t, u, z, r, qa, cand * cand, x0, p0, store=False)[0]
            if ll_c > y1:
                best = cand
    elif i == len(grid) - 1:
        logger.warning("fusion: the most likely bias random walk is the largest tried (%.3g m/s^3/sqrt(Hz)); "
                       "the accelerometer does not match the vision at low frequency (axis, sign, offset?)", best)
    return float(best), {"bias_random_walk_m_s3": [float(w) for w in grid], "log_likelihood": [float(v) for v in ll],
                         "on_edge": i in (0, len(grid) - 1)}


# ---------------------------------------------------------------------------
# baselines
# ---------------------------------------------------------------------------

def vision_only(t_query_s, t_vis_s, disp_m, *, valid=None, method="cubic") -> np.ndarray:
    """Vision displacement interpolated to ``t_query_s`` (baseline for the fusion).

    Parameters
    ----------
    t_query_s : (k,) array_like
        Times to interpolate to, s.
    t_vis_s, disp_m : (m,) array_like
        Vision times (strictly increasing) and displacements, m.
    valid : (m,) array_like of bool, optional
        False for samples to leave out (non-finite ones are left out too).
    method : {"cubic", "linear"}
        Not-a-knot cubic spline (:class:`scipy.interpolate.CubicSpline`) or piecewise linear.

    Returns
    -------
    (k,) ndarray
        Interpolated displacement, m; NaN outside the span of the valid samples.

    Examples
    --------
    >>> vision_only([0.5, 1.5, 3.0], [0.0, 1.0, 2.0], [0.0, 1.0, 4.0], method="linear")
    array([0.5, 2.5, nan])
    """
    from scipy.interpolate import CubicSpline

    tq = _vector(t_query_s, "t_query_s")
    t = _times(t_vis_s, "t_vis_s")
    z = _vector(disp_m, "disp_m")
    _same_length(z, "disp_m", t.size, "t_vis_s")
    ok = _mask(valid, t.size, "valid") & np.isfinite(z)
    if method not in ("cubic", "linear"):
        raise OptivibError(f"method {method!r}: expected 'cubic' or 'linear'")
    need = 4 if method == "cubic" else 2
    if ok.sum() < need:
        raise OptivibError(f"disp_m: expected at least {need} valid samples for {method} interpolation, "
                           f"got {int(ok.sum())}")
    tv, zv = t[ok], z[ok]
    out = CubicSpline(tv, zv)(tq) if method == "cubic" else np.interp(tq, tv, zv)
    out = np.asarray(out, float)
    out[(tq < tv[0]) | (tq > tv[-1]) | ~np.isfinite(tq)] = np.nan
    return out


def imu_only(t_s, acc_m_s2, band_hz, **kwargs):
    """Band-passed, frequency-domain double integration of the acceleration (baseline for the fusion).

    A thin wrapper of :func:`optivib.sensors.integrate_displacement` (Yang et al.,
    Section 4: static mean removed, zero-phase Butterworth band-pass, division by
    ``(i 2 pi f)^2``); the rigid motion below the band is lost by design.

    Parameters
    ----------
    t_s, acc_m_s2 : (n,) array_like
        Sample times, s, and acceleration, m/s^2.
    band_hz : (float, float)
        Pass band, Hz.
    **kwargs
        Passed on to :func:`optivib.sensors.integrate_displacement` (``order``, ``static``, ``valid``, ...).

    Returns
    -------
    optivib.sensors.ImuVibration
        ``.t_s``, ``.disp_m``, ``.vel_m_s``, ``.valid`` (False within the taper at the ends), ...
    """
    from ..sensors import integrate_displacement

    return integrate_displacement(t_s, acc_m_s2, band_hz, **kwargs)
