"""The contact-sensor reference of the TCP: rigid pose from the joint encoders plus IMU vibration.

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

__all__ = ["REFERENCE_COLUMNS", "ReferenceTCP", "imu_world_acceleration", "reference_tcp", "write_reference_rows"]

G_M_S2 = 9.80665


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
                  mount_rpy_deg=(0.0, 0.0, 0.0), order: int = 4, rotate: bool = True) -> ReferenceTCP:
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
    """
    from ..sensors import integrate_displacement, static_interval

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
    settings = dict(model=chain.name, band_hz=list(band_hz), order=order, axes=axes, rotated=rotated,
                    imu_link=imu_link, mount_rpy_deg=list(mount_rpy_deg),
                    stationary_s=[st.t0_s, st.t1_s], stationary_detected=bool(st.detected),
                    encoder_rate_hz=encoders.fs_hz, imu_rate_hz=imu.fs_hz,
                    time_base="encoder samples inside the IMU's span; IMU vibration interpolated (linear)")
    return ReferenceTCP(t_s=t_out, xyz_m=rig + vib_out, xyz_rigid_m=rig, xyz_vib_m=vib_out,
                        within_limits=poses.within_limits[sel], rotated=rotated, settings=settings)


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
