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
    ref = reference_tcp(enc, imu, chain, band_hz=(1.0, 30.0), stationary_s=(0.1, 0.9), method="paper",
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
    rot = reference_tcp(enc, imu, chain, band_hz=(1.0, 30.0), stationary_s=(0.1, 0.9), method="paper",
                        mount_rpy_deg=(-90.0, 0.0, 0.0))
    raw = reference_tcp(enc, imu, chain, band_hz=(1.0, 30.0), stationary_s=(0.1, 0.9), rotate=False,
                        method="paper")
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


# -- the complementary reference: start-stop moves, four modes 2-25 Hz, 16-bit encoders, IMU noise 0.02 m/s^2 ----
SS_MODES = ((2.3, 0.03, 0.004), (6.1, 0.02, 0.002), (13.7, 0.02, 0.001), (24.2, 0.015, 0.0004))
SS_STOPS = (3.5, 7.0, 10.5)


def _ss_vib(t, deriv=False):
    """Each stop excites the four modes again (a hydraulic stop is a shock): damped sines, some horizontal."""
    t = np.asarray(t, float)
    z = np.zeros_like(t)
    for ts in SS_STOPS:
        tau = np.clip(t - ts, 0, None)
        for f, zeta, a in SS_MODES:
            w = 2 * np.pi * f
            wd = w * math.sqrt(1 - zeta * zeta)
            e = np.exp(-zeta * w * tau)
            v = a * e * ((-zeta * w) * np.sin(wd * tau) + wd * np.cos(wd * tau)) if deriv else a * e * np.sin(wd * tau)
            z += np.where(t >= ts, v, 0.0)
    return np.column_stack([0.3 * z, 0.1 * z, z])


@pytest.fixture(scope="module")
def start_stop():
    chain = load_model("concrete-pump")
    q0 = np.deg2rad([10.0, 40.0, -80.0, 60.0])
    d1 = solve_joint_step(chain, q0, [0.3, 0.0, 0.8])
    d2 = solve_joint_step(chain, q0 + d1, [-0.2, 0.1, -0.5])
    d3 = solve_joint_step(chain, q0 + d1 + d2, [0.1, -0.1, 0.4])
    motion = BoomMotion(chain, q0, d1, 2.0, 3.5, _ss_vib, lambda t: _ss_vib(t, True),
                        more_moves=((5.5, 7.0, d2), (9.0, 10.5, d3)))
    rec = sensor_recordings(motion, 0.0, 14.0, mount=mount_rotation((-90.0, 0.0, 0.0)), seed=5,
                            accel_noise_m_s2=0.02)  # encoder noise 0.002 deg (~0.4 LSB) before quantisation
    e, i = rec["encoders"], rec["imu"]
    step = 2 * np.pi / 2 ** 16
    q = np.round(e["q_rad"] / step) * step  # 16-bit encoders
    n = chain.joint_names
    enc = SensorTable(path="enc.csv", t_s=e["t_s"], channels={k: q[:, j] for j, k in enumerate(n)},
                      units={k: "rad" for k in n}, valid=np.ones(e["t_s"].size, bool),
                      reason=np.full(e["t_s"].size, "ok"), fs_hz=1000.0, jitter=0.0, gaps=())
    imu = SensorTable(path="imu.csv", t_s=i["t_s"],
                      channels={a: i["f_m_s2"][:, j] for j, a in enumerate(("ax", "ay", "az"))},
                      units={a: "m/s2" for a in ("ax", "ay", "az")}, valid=np.ones(i["t_s"].size, bool),
                      reason=np.full(i["t_s"].size, "ok"), fs_hz=500.0, jitter=0.0, gaps=())
    return chain, motion, enc, imu


def test_complementary_reference_counts_nothing_twice(start_stop):
    """Issue 14's goal: Z RMS error against truth <= 0.3 mm (measured 0.19); the paper's construction on the
    same record counts the moves' content inside 0.5-40 Hz twice (measured 21.6 mm)."""
    chain, motion, enc, imu = start_stop
    out = {}
    for method in ("complementary", "paper"):
        ref = reference_tcp(enc, imu, chain, band_hz=(0.5, 40.0), stationary_s=(0.2, 1.8),
                            mount_rpy_deg=(-90.0, 0.0, 0.0), method=method)
        inner = (ref.t_s > 2.0) & (ref.t_s < 12.0)  # 2 s from the record ends (the filters' edges)
        err = (ref.xyz_m - motion.position_m(ref.t_s))[inner]
        out[method] = (np.sqrt(np.mean(err ** 2, axis=0)), ref)
    rms_c, ref_c = out["complementary"]
    rms_p, _ = out["paper"]
    assert rms_c[2] <= 0.3e-3, rms_c
    assert rms_p[2] > 10 * rms_c[2], (rms_p, rms_c)
    s = ref_c.settings
    # the crossover from the sensors' noise lies above 0.5 Hz here, so it is capped at the band's low edge
    assert s["crossover_hz"] == [0.5, 0.5, 0.5] and s["crossover_from"].startswith("sensor noise")
    # the accelerometer's noise density: 0.02 m/s^2 white at 500 Hz = 0.02 / sqrt(250), within 10 %
    np.testing.assert_allclose(s["accel_noise_density_m_s2_rthz"], 0.02 / np.sqrt(250), rtol=0.1)
    # the predicted sigma is the right size: within a factor 2 of the measured RMS on Z (0.12 vs 0.19 mm)
    assert 0.5 < s["predicted_sigma_m"][2] / rms_c[2] < 2.0


def test_complementary_needs_three_rotated_axes(start_stop):
    from optivib import OptivibError

    chain, motion, enc, imu = start_stop
    with pytest.raises(OptivibError, match="three accelerometer axes rotated"):
        reference_tcp(enc, imu, chain, band_hz=(0.5, 40.0), rotate=False)
