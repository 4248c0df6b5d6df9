"""The contact-sensor reference TCP (encoders + model + IMU vibration) on a synthetic boom with known truth."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optivib.kinematics import load_model
from optivib.kinematics._reference import reference_tcp
from optivib.sensors import SensorTable, mount_rotation
from optivib.synth import BoomMotion, sensor_recordings, solve_joint_step

MODES = ((3.2, 0.02, 0.004), (11.7, 0.02, 0.0015))  # f Hz, damping, amplitude m (vertical)
T_SHOCK = 1.0


def _vib(t, deriv=False):
    t = np.asarray(t, float)
    tau = np.clip(t - T_SHOCK, 0, None)
    on = t >= T_SHOCK
    z_out = np.zeros_like(t)
    for f, z, a in MODES:
        w = 2 * np.pi * f
        wd = w * math.sqrt(1 - z * z)
        e = np.exp(-z * w * tau)
        v = a * e * ((-z * w) * np.sin(wd * tau) + wd * np.cos(wd * tau)) if deriv else a * e * np.sin(wd * tau)
        z_out += np.where(on, v, 0.0)
    return np.column_stack([0.25 * z_out, np.zeros_like(z_out), z_out])  # some horizontal vibration too


@pytest.fixture(scope="module")
def boom():
    chain = load_model("concrete-pump")
    q0 = np.deg2rad([10.0, 40.0, -80.0, 60.0])  # last boom pitched up by 20 deg
    dq = solve_joint_step(chain, q0, [0.015, 0.0, 0.120])
    motion = BoomMotion(chain, q0, dq, 1.0, 4.5, lambda t: _vib(t), lambda t: _vib(t, True))
    mount = mount_rotation((-90.0, 0.0, 0.0))  # IMU z axis normal to the boom's top face
    rec = sensor_recordings(motion, 0.0, 9.0, mount=mount, seed=3)
    e, i = rec["encoders"], rec["imu"]
    n = chain.joint_names
    enc = SensorTable(path="enc.csv", t_s=e["t_s"], channels={k: e["q_rad"][:, j] for j, k in enumerate(n)},
                      units={k: "rad" for k in n}, valid=np.ones(e["t_s"].size, bool),
                      reason=np.full(e["t_s"].size, "ok"), fs_hz=1000.0, jitter=0.0, gaps=())
    imu = SensorTable(path="imu.csv", t_s=i["t_s"], channels={a: i["f_m_s2"][:, j] for j, a in enumerate(("ax", "ay", "az"))},
                      units={a: "m/s2" for a in ("ax", "ay", "az")}, valid=np.ones(i["t_s"].size, bool),
                      reason=np.full(i["t_s"].size, "ok"), fs_hz=500.0, jitter=0.0, gaps=())
    return chain, motion, enc, imu


def test_reference_recovers_rigid_and_vibration(boom):
    chain, motion, enc, imu = boom
    ref = reference_tcp(enc, imu, chain, band_hz=(1.0, 30.0), stationary_s=(0.1, 0.9),
                        mount_rpy_deg=(-90.0, 0.0, 0.0))
    assert ref.rotated and ref.within_limits.all()
    true_rigid = motion.rigid_m(ref.t_s)
    # encoder noise (0.002 deg per joint) through the model: sigma_p^2 = sum_j (dp/dq_j)^2 sigma_q^2
    q = motion.q0_rad
    h = 1e-7
    J = np.stack([(chain.fk((q + h * e)[None]).position_m[0] - chain.fk((q - h * e)[None]).position_m[0]) / (2 * h)
                  for e in np.eye(q.size)], axis=1)
    sigma_p = np.sqrt((J ** 2).sum(axis=1)) * math.radians(0.002)
    err = ref.xyz_rigid_m - true_rigid
    rms = np.sqrt(np.mean(err ** 2, axis=0))
    np.testing.assert_allclose(rms, sigma_p, rtol=0.1)  # 9000 samples: the RMS is known to ~1 %
    # vibration: the band-pass keeps 1-30 Hz; the modes sit at 3.2 and 11.7 Hz. The accelerometer's white noise
    # (0.02 m/s^2 at 500 Hz: PSD 1.6e-6 (m/s^2)^2/Hz) integrates to sqrt(PSD / (2 pi)^4 / 3) ~ 0.018 mm in the
    # band; the rigid lift leaks a little above 1 Hz.  Away from the record ends and the shock onset, the error
    # stays within 0.05 mm (5 % of the 1 mm RMS vibration)
    true_vib = _vib(ref.t_s)
    sel = (ref.t_s > 1.5) & (ref.t_s < 8.0)
    err = ref.xyz_vib_m[sel, 2] - true_vib[sel, 2]
    assert np.sqrt(np.mean(err ** 2)) < 5e-5
    np.testing.assert_allclose(ref.xyz_m, ref.xyz_rigid_m + ref.xyz_vib_m, atol=1e-12)


def test_rotation_into_the_world_frame_matters(boom):
    chain, motion, enc, imu = boom
    rot = reference_tcp(enc, imu, chain, band_hz=(1.0, 30.0), stationary_s=(0.1, 0.9),
                        mount_rpy_deg=(-90.0, 0.0, 0.0))
    raw = reference_tcp(enc, imu, chain, band_hz=(1.0, 30.0), stationary_s=(0.1, 0.9), rotate=False)
    assert not raw.rotated
    true_vib = _vib(rot.t_s)[:, 2]
    sel = (rot.t_s > 1.5) & (rot.t_s < 8.0)
    e_rot = np.sqrt(np.mean((rot.xyz_vib_m[sel, 2] - true_vib[sel]) ** 2))
    e_raw = np.sqrt(np.mean((raw.xyz_vib_m[sel, 2] - true_vib[sel]) ** 2))
    # the IMU's z axis leans 20 deg from vertical: the raw axis sees cos(20) of the vertical and sin(20) of
    # the horizontal vibration (~9 % error); rotated, only the band-pass error is left
    assert e_raw > 3 * e_rot
    assert 0.04 < e_raw / np.sqrt(np.mean(true_vib[sel] ** 2)) < 0.2


def test_errors_name_the_missing_columns(boom):
    from optivib import OptivibError

    chain, motion, enc, imu = boom
    with pytest.raises(OptivibError, match="no accelerometer column gx"):
        reference_tcp(enc, imu, chain, band_hz=(1.0, 30.0), axes=["gx"])
    shifted = SensorTable(path="late.csv", t_s=imu.t_s + 100.0, channels=imu.channels, units=imu.units,
                          valid=imu.valid, reason=imu.reason, fs_hz=500.0, jitter=0.0, gaps=())
    with pytest.raises(OptivibError, match="do not overlap in time"):
        reference_tcp(enc, shifted, chain, band_hz=(1.0, 30.0))
