"""The contact-sensor reference of the TCP: rigid pose from the joint encoders plus IMU vibration.

Two constructions (``method``):

* ``"complementary"`` (default): the encoders carry the low frequencies and the IMU the high ones,
  through one crossover ``f_c``, so that nothing is counted twice::

      x = LP_hi[ r + H_bwd(G_fwd(a - r'')) ],   H = Butterworth high-pass at f_c,  G = H / s^2

  ``G`` forward then ``H`` backward is the zero-phase ``|H|^2 / (i w)^2``, so ``x = (1 - |H|^2) r +
  |H|^2 II[a]`` (``II``: double integration): the rigid FK position ``r`` below ``f_c`` (its part
  above is cancelled by subtracting the FK-predicted acceleration ``r''`` from the IMU's) plus the
  IMU's displacement above ``f_c``, all band-limited to the band's high edge (``LP_hi``, zero phase).
  ``f_c`` is where the two sensors' displacement noise spectra cross, per axis: encoder noise ``S_e``
  (quantisation x lever arm, or the scatter at rest; white) against ``n_a^2 / (2 pi f)^4`` of the
  accelerometer's noise density ``n_a``, both measured in the stationary interval - never above the
  band's low edge, since the encoders do not see the vibration (or given).  The predicted sigma of the
  result is written with it.
* ``"paper"``: Yang et al.'s ``x = r + II[BP a]`` (below).  On a boom whose rigid moves have content
  inside the IMU band (start-stop moves), the rigid motion there is counted twice: once in ``r``,
  once in the IMU's acceleration.

Yang et al. (Section 4.3) add the rigid TCP displacement from the encoders
and the kinematic model (no vibration in it: the encoders measure the
joints, not the bending of the booms) to the vibration displacement from the
IMU near the TCP (band-passed, doubly integrated in the frequency domain).
The two streams have different rates (encoders 1000 Hz, IMU 500 Hz); the
result is given on the encoder time base, inside the IMU's time span.

The IMU is fixed to the last boom and turns with it.  The paper takes its
z axis as vertical; here, when the IMU has three axes, its specific force is
rotated into the world frame with the link's orientation from the forward
kinematics (and the IMU's mounting rotation on the link), the gravity and
the accelerometer bias are removed with the static interval, and the
vertical vibration is the world Z component:

    a_world = R_world_link R_link_imu (f - b) + g_world,   g_world = (0, 0, -9.80665) m/s^2

with the bias ``b = f_static - (R_world_link R_link_imu)_static^T (0, 0, 9.80665)``
from the stationary interval, where the boom's pose is known from the encoders.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._errors import OptivibError

__all__ = ["REFERENCE_COLUMNS", "ReferenceTCP", "imu_world_acceleration", "reference_tcp", "write_reference_rows",
           "METHODS"]

G_M_S2 = 9.80665
METHODS = ("complementary", "paper")


@dataclass(frozen=True)
class ReferenceTCP:
    """Reference TCP on the encoder time base.

    Attributes
    ----------
    t_s : (n,) ndarray
        Encoder times inside the IMU's span, s.
    xyz_m : (n, 3) ndarray
        Rigid TCP position plus vibration, world frame, m.
    xyz_rigid_m : (n, 3) ndarray
        Rigid TCP position from the encoders and the model, m.
    xyz_vib_m : (n, 3) ndarray
        Vibration displacement from the IMU (world axes when rotated; else only
        the measured axis is non-zero, along world Z), m.
    within_limits : (n,) bool ndarray
        The joint angles are inside the model's limits.
    rotated : bool
        The IMU's axes were rotated into the world frame.
    settings : dict
    """

    t_s: np.ndarray
    xyz_m: np.ndarray
    xyz_rigid_m: np.ndarray
    xyz_vib_m: np.ndarray
    within_limits: np.ndarray
    rotated: bool
    settings: dict = field(default_factory=dict)


def _interp_rows(t_new, t, y):
    return np.column_stack([np.interp(t_new, t, y[:, j]) for j in range(y.shape[1])])


def _check_columns(encoders, imu, chain, axes):
    names = chain.joint_names
    missing = [n for n in names if n not in encoders.channels]
    if missing:
        raise OptivibError(f"{encoders.path}: no column for joint(s) {', '.join(missing)} of model {chain.name} "
                           f"(columns: {', '.join(encoders.channels)})")
    missing = [a for a in axes if a not in imu.channels]
    if missing:
        raise OptivibError(f"{imu.path}: no accelerometer column {', '.join(missing)} "
                           f"(columns: {', '.join(imu.channels)})")


def _joints(encoders, chain):
    q = np.column_stack([encoders.channels[n] for n in chain.joint_names])
    ok = encoders.valid & np.all(np.isfinite(q), axis=1)
    if ok.sum() < 2:
        raise OptivibError(f"{encoders.path}: fewer than 2 valid encoder samples")
    return encoders.t_s[ok], q[ok]


def _accelerations(imu, axes):
    acc = np.column_stack([imu.channels[a] for a in axes])
    if not imu.valid.all():
        # the integration needs a uniform, gap-free record: fill flagged samples from their neighbours
        good = imu.valid & np.all(np.isfinite(acc), axis=1)
        if good.mean() < 0.95:
            raise OptivibError(f"{imu.path}: {100 * (1 - good.mean()):.0f} % of the IMU samples are invalid")
        acc = _interp_rows(imu.t_s, imu.t_s[good], acc[good])
    return acc


def imu_world_acceleration(encoders, imu, chain, *, axes=("ax", "ay", "az"), stationary_s=None,
                           imu_link: int | None = None, mount_rpy_deg=(0.0, 0.0, 0.0)):
    """The IMU's acceleration in the world frame, gravity and bias removed (module docstring).

    Returns
    -------
    a_world_m_s2 : (n_imu, 3) ndarray
        At the IMU times (``imu.t_s``).
    bias_m_s2 : (3,) ndarray
        Accelerometer bias (IMU axes) from the stationary interval.
    static : StaticInit
        The stationary interval used.
    """
    from scipy.spatial.transform import Rotation

    from ..sensors import mount_rotation, orientation_from_quaternions, static_interval

    axes = list(axes)
    if len(axes) != 3:
        raise OptivibError(f"rotating into the world frame needs three accelerometer axes, got {', '.join(axes)}")
    _check_columns(encoders, imu, chain, axes)
    t_enc, q = _joints(encoders, chain)
    acc = _accelerations(imu, axes)
    t_imu = imu.t_s
    st = static_interval(t_imu, acc, interval_s=stationary_s)
    link = chain.frames(q)[:, -1 if imu_link is None else imu_link]
    quat = Rotation.from_matrix(link[:, :3, :3] @ mount_rotation(mount_rpy_deg)).as_quat()
    R = orientation_from_quaternions(t_imu, t_enc, quat)  # (n_imu, 3, 3): world <- imu
    in_static = (t_imu >= st.t0_s) & (t_imu <= st.t1_s)
    R_static = Rotation.from_matrix(R[in_static]).mean().as_matrix()
    bias = np.asarray(st.mean_m_s2, float) - R_static.T @ np.array([0.0, 0.0, G_M_S2])
    a_world = np.einsum("nij,nj->ni", R, acc - bias) - np.array([0.0, 0.0, G_M_S2])
    return a_world, bias, st


def reference_tcp(encoders, imu, chain, *, band_hz: tuple[float, float], axes=("ax", "ay", "az"),
                  stationary_s: tuple[float, float] | None = None, imu_link: int | None = None,
                  mount_rpy_deg=(0.0, 0.0, 0.0), order: int = 4, rotate: bool = True,
                  method: str = "complementary", crossover_hz: float | None = None) -> ReferenceTCP:
    """Rigid TCP from encoders plus IMU vibration, on the encoder time base.

    Parameters
    ----------
    encoders : SensorTable
        Joint angles (SI), channels named as the model's joints.
    imu : SensorTable
        Accelerometer channels ``axes`` (SI, m/s^2).  One axis: used as the
        vertical, as measured (the paper); three axes with ``rotate``: rotated
        into the world frame first (module docstring).
    chain : Chain
        The kinematic model (:func:`optivib.kinematics.load_model`).
    band_hz : (lo, hi)
        Vibration band of the IMU integration.
    stationary_s : (t0, t1), optional
        Interval where the machine is at rest (default: detected).
    imu_link : int, optional
        Index of the link frame the IMU is fixed to (``chain.frames`` index;
        default: the last link, before the tool transform).
    mount_rpy_deg : (3,)
        The IMU's rotation on that link (:func:`optivib.sensors.mount_rotation`).
    method : {"complementary", "paper"}
        See the module docstring.  ``"complementary"`` needs three axes rotated into the world frame;
        ``band_hz``'s high edge is its upper limit, its low edge is replaced by the crossover.
    crossover_hz : float, optional
        ``"complementary"``: the crossover (default: from the sensors' noise).
    """
    from ..sensors import integrate_displacement, static_interval

    if method not in METHODS:
        raise OptivibError(f"method {method!r}: expected one of {', '.join(METHODS)}")
    axes = list(axes)
    _check_columns(encoders, imu, chain, axes)
    t_enc, q = _joints(encoders, chain)
    poses = chain.fk(q)
    rigid = poses.position_m
    t0, t1 = max(t_enc[0], imu.t_s[0]), min(t_enc[-1], imu.t_s[-1])
    if t1 - t0 <= 0:
        raise OptivibError(f"{encoders.path} ({t_enc[0]:.3f}-{t_enc[-1]:.3f} s) and {imu.path} "
                           f"({imu.t_s[0]:.3f}-{imu.t_s[-1]:.3f} s) do not overlap in time")
    t_imu = imu.t_s
    rotated = bool(rotate and len(axes) == 3)
    if method == "complementary":
        if not rotated:
            raise OptivibError("the complementary reference needs three accelerometer axes rotated into the world "
                               "frame (--axis ax ay az, without --no-rotation); --method paper takes one axis")
        return _complementary(encoders, imu, chain, t_enc, q, poses, band_hz, axes, stationary_s, imu_link,
                              mount_rpy_deg, order, crossover_hz, (t0, t1))
    if rotated:
        a_world, _, st = imu_world_acceleration(encoders, imu, chain, axes=axes, stationary_s=stationary_s,
                                                imu_link=imu_link, mount_rpy_deg=mount_rpy_deg)
        vib = np.column_stack([integrate_displacement(t_imu, a_world[:, j], band_hz, order=order).disp_m
                               for j in range(3)])
    else:
        az = _accelerations(imu, axes)[:, -1]
        st = static_interval(t_imu, az, interval_s=stationary_s)
        v = integrate_displacement(t_imu, az - float(np.ravel(st.mean_m_s2)[-1]), band_hz, order=order).disp_m
        vib = np.column_stack([np.zeros_like(v), np.zeros_like(v), v])
    sel = (t_enc >= t0) & (t_enc <= t1)
    t_out = t_enc[sel]
    vib_out = _interp_rows(t_out, t_imu, vib)
    rig = rigid[sel]
    settings = dict(method="paper", model=chain.name, band_hz=list(band_hz), order=order, axes=axes, rotated=rotated,
                    imu_link=imu_link, mount_rpy_deg=list(mount_rpy_deg),
                    stationary_s=[st.t0_s, st.t1_s], stationary_detected=bool(st.detected),
                    encoder_rate_hz=encoders.fs_hz, imu_rate_hz=imu.fs_hz,
                    time_base="encoder samples inside the IMU's span; IMU vibration interpolated (linear)")
    return ReferenceTCP(t_s=t_out, xyz_m=rig + vib_out, xyz_rigid_m=rig, xyz_vib_m=vib_out,
                        within_limits=poses.within_limits[sel], rotated=rotated, settings=settings)


def _second_difference(x: np.ndarray, dt: float) -> np.ndarray:
    """``x''`` by the central second difference of ``x`` held at its end values beyond the record (at rest),
    per column: exactly the sequence whose ``G`` response cancels ``H x`` (an end sample copied instead
    would put an impulse of the encoders' noise into the double integration)."""
    xp = np.pad(x, ((1, 1), (0, 0)), mode="edge")
    return (xp[2:] - 2 * xp[1:-1] + xp[:-2]) / dt ** 2


def _encoder_position_noise_m(chain, t_enc, q, st, rigid) -> tuple[np.ndarray, dict]:
    """Per world axis, the TCP position noise the encoders give (m): the larger of the rigid position's
    scatter at rest and the quantisation (each joint's smallest step, through the FK Jacobian)."""
    rest = (t_enc >= st.t0_s) & (t_enc <= st.t1_s)
    scatter = rigid[rest].std(axis=0) if rest.sum() > 10 else np.zeros(3)
    qm = np.median(q[rest] if rest.any() else q, axis=0)
    var_q = np.zeros(3)
    steps = []
    for j in range(q.shape[1]):
        d = np.abs(np.diff(q[:, j]))
        step = float(d[d > 0].min()) if np.any(d > 0) else 0.0
        steps.append(step)
        h = 1e-7
        e = np.eye(q.shape[1])[j]
        J = (chain.fk((qm + h * e)[None]).position_m[0] - chain.fk((qm - h * e)[None]).position_m[0]) / (2 * h)
        var_q += (J * step) ** 2 / 12.0
    sigma = np.sqrt(np.maximum(scatter ** 2, var_q))
    return sigma, {"encoder_steps_rad": steps, "encoder_scatter_at_rest_m": scatter.tolist(),
                   "encoder_quantisation_m": np.sqrt(var_q).tolist()}


def _complementary_filters(fc_hz: float, fs_hz: float, order: int):
    """Second-order sections of ``G = H / s^2`` and ``H`` (Butterworth high-pass of ``order`` at ``fc_hz``,
    analog, by the bilinear transform): ``H`` backward after ``G`` forward is ``|H|^2 / (i w)^2``, zero
    phase.  (Sections, not polynomials: the poles sit within 1e-2 of z = 1.)"""
    from scipy.signal import bilinear_zpk, butter, zpk2sos

    if order < 2:
        raise OptivibError(f"order {order}: the complementary filter needs a high-pass of order >= 2")
    z, p, k = butter(order, 2 * np.pi * fc_hz, btype="highpass", analog=True, output="zpk")
    # H = k s^n / prod(s - p); G = H / s^2 has two zeros at s = 0 fewer
    G = zpk2sos(*bilinear_zpk(np.zeros(order - 2), p, k, fs_hz))
    H = zpk2sos(*bilinear_zpk(np.zeros(order), p, k, fs_hz))
    return G, H


def _complementary(encoders, imu, chain, t_enc, q, poses, band_hz, axes, stationary_s, imu_link, mount_rpy_deg,
                   order, crossover_hz, span) -> ReferenceTCP:
    """The complementary construction (module docstring), on the encoder time base inside ``span``."""
    from scipy.signal import butter, resample_poly, sosfilt, sosfiltfilt, sosfreqz

    a_world, _, st = imu_world_acceleration(encoders, imu, chain, axes=axes, stationary_s=stationary_s,
                                            imu_link=imu_link, mount_rpy_deg=mount_rpy_deg)
    t_imu, fs, fs_enc = imu.t_s, float(imu.fs_hz), float(encoders.fs_hz)
    rigid = poses.position_m
    lo, hi = float(band_hz[0]), float(band_hz[1])
    # the rigid TCP at the IMU times: the encoder series low-passed below the IMU's Nyquist first
    up, down = _ratio(fs, fs_enc)
    r_dec = resample_poly(rigid - rigid[0], up, down, axis=0, padtype="line") + rigid[0]
    t_dec = t_enc[0] + np.arange(r_dec.shape[0]) * (down / up) / fs_enc
    r_imu = _interp_rows(t_imu, t_dec, r_dec)
    # the sensors' noise, from the stationary interval (or the encoders' quantisation)
    rest = (t_imu >= st.t0_s) & (t_imu <= st.t1_s)
    n_a = a_world[rest].std(axis=0) / np.sqrt(fs / 2.0)  # m/s^2/sqrt(Hz), white
    sig_e, enc_info = _encoder_position_noise_m(chain, t_enc, q, st, rigid)
    S_e = sig_e ** 2 / (fs_enc / 2.0)  # m^2/Hz, white up to the encoders' Nyquist
    f_floor = 2.0 / (t_imu[-1] - t_imu[0])  # two cycles over the record
    if crossover_hz is None:
        # where the displacement noise spectra cross, per axis - but never above the band's low edge: below
        # the crossover the encoders carry the motion, and they do not see the vibration
        f_noise = (n_a ** 2 / np.maximum(S_e, 1e-30)) ** 0.25 / (2 * np.pi)
        fc = np.clip(f_noise, f_floor, lo)
        how = "sensor noise" if np.all(f_noise <= lo) else "sensor noise, capped at the band's low edge"
    else:
        f_noise = np.full(3, np.nan)
        fc = np.full(3, float(crossover_hz))
        if not (0 < crossover_hz < 0.5 * fs):
            raise OptivibError(f"crossover {crossover_hz:g} Hz: expected 0 < crossover < the IMU's Nyquist "
                               f"{0.5 * fs:g} Hz")
        how = "given"
    # x = r + H_backward(G_forward(a - r'')): r low-passed and the IMU's displacement high-passed at fc,
    # exactly complementary (the rigid acceleration removed from the IMU's is r's own content above fc)
    d = a_world - _second_difference(r_imu, 1.0 / fs)
    x_imu = np.empty_like(r_imu)
    # and band-limited to the band's high edge (zero phase): above it the encoders' noise would pass
    sos_lp = butter(order, min(hi, 0.45 * fs), btype="lowpass", fs=fs, output="sos")
    f = np.linspace(1e-3, fs / 2, 20000)
    df = f[1] - f[0]
    LP2 = np.abs(sosfreqz(sos_lp, worN=f, fs=fs)[1]) ** 2
    var = []
    for j in range(3):
        G, H = _complementary_filters(float(fc[j]), fs, order)
        y = sosfilt(G, d[:, j])
        x_imu[:, j] = r_imu[:, j] + sosfilt(H, y[::-1])[::-1]
        # predicted sigma: encoder noise through (1 - |H|^2 cos^2(w T / 2)) |LP|^2 (the discrete second
        # difference against the bilinear s^2), accelerometer noise through |H|^2 |LP|^2 / w^2
        H2 = np.abs(sosfreqz(H, worN=f, fs=fs)[1]) ** 2
        Le = (1 - H2 * np.cos(np.pi * f / fs) ** 2) * LP2
        var.append(float(np.sum(Le ** 2 * S_e[j] + (H2 * LP2) ** 2 * n_a[j] ** 2 / (2 * np.pi * f) ** 4) * df))
    x_imu = sosfiltfilt(sos_lp, x_imu - x_imu[0], axis=0) + x_imu[0]
    # and the orientation the encoders give the IMU: its error tilts gravity into the acceleration, an offset
    # that changes with each move (quantisation), double-integrated above fc: ~ g sigma_theta / (2 pi fc)^2
    rest_e = (t_enc >= st.t0_s) & (t_enc <= st.t1_s)
    var_theta = sum(s_ ** 2 / 12.0 for s_ in enc_info["encoder_steps_rad"]) + (
        float(np.sum(q[rest_e].var(axis=0))) if rest_e.sum() > 10 else 0.0)
    sig_tilt = G_M_S2 * np.sqrt(var_theta) / (2 * np.pi * fc) ** 2
    var = [v + float(st_) ** 2 for v, st_ in zip(var, sig_tilt)]
    t0, t1 = span
    sel = (t_enc >= t0) & (t_enc <= t1)
    t_out = t_enc[sel]
    x_out = _interp_rows(t_out, t_imu, x_imu)
    rig = rigid[sel]
    settings = dict(method="complementary", model=chain.name, band_hz=[lo, hi], crossover_hz=fc.tolist(),
                    crossover_from=how, noise_crossover_hz=f_noise.tolist(), order=order, axes=axes, rotated=True,
                    imu_link=imu_link, mount_rpy_deg=list(mount_rpy_deg), stationary_s=[st.t0_s, st.t1_s],
                    stationary_detected=bool(st.detected), encoder_rate_hz=fs_enc, imu_rate_hz=fs,
                    accel_noise_density_m_s2_rthz=n_a.tolist(), encoder_position_noise_m=sig_e.tolist(),
                    predicted_sigma_m=np.sqrt(var).tolist(), tilt_sigma_m=sig_tilt.tolist(), **enc_info,
                    time_base="encoder samples inside the IMU's span; the combination interpolated (linear)")
    return ReferenceTCP(t_s=t_out, xyz_m=x_out, xyz_rigid_m=rig, xyz_vib_m=x_out - rig,
                        within_limits=poses.within_limits[sel], rotated=True, settings=settings)


def _ratio(fs_out: float, fs_in: float) -> tuple[int, int]:
    """``(up, down)`` with ``fs_in * up / down`` = ``fs_out`` (to 1e-6), small integers."""
    from fractions import Fraction

    fr = Fraction(fs_out / fs_in).limit_denominator(1000)
    return fr.numerator, fr.denominator


REFERENCE_COLUMNS = ("t_s", "X_mm", "Y_mm", "Z_mm", "X_rigid_mm", "Y_rigid_mm", "Z_rigid_mm", "X_vib_mm",
                     "Y_vib_mm", "Z_vib_mm", "within_limits")


def write_reference_rows(f, ref: ReferenceTCP) -> None:
    """Write ``ref`` as CSV (:data:`REFERENCE_COLUMNS`, mm) to an open text file."""
    import csv

    w = csv.writer(f, lineterminator="\n")
    w.writerow(REFERENCE_COLUMNS)
    mm = np.column_stack([ref.xyz_m, ref.xyz_rigid_m, ref.xyz_vib_m]) * 1000.0
    for k in range(ref.t_s.size):
        w.writerow([f"{ref.t_s[k]:.9g}", *(f"{v:.6f}" for v in mm[k]), int(bool(ref.within_limits[k]))])
