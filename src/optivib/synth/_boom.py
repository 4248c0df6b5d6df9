"""A boom moving by its kinematic model, and the contact sensors that would see it: encoders and an IMU.

The rigid motion comes from the joints: ``q(t) = q0 + s(u) dq`` with the
minimum-jerk profile ``s(u) = 10u^3 - 15u^4 + 6u^5`` between ``t1`` and
``t2`` (and as many further start-stop moves ``(t1, t2, dq)`` as given), ``dq`` solved (Gauss-Newton on the forward kinematics) so that the
TCP moves by a given step.  The vibration is a world-frame displacement
added to it (the bending of the booms, which the encoders do not see).

The sensors:

* **encoders** sample ``q(t)`` (plus white noise) - no vibration;
* an **accelerometer** fixed to a link measures the specific force in its
  own axes, ``f = R^T (a - g) + b + n`` with ``g = (0, 0, -9.80665) m/s^2``,
  the link's orientation ``R`` from the kinematics (and a mounting
  rotation), a bias ``b`` and white noise ``n``.  Each sample is the mean
  acceleration over its sampling interval (an integrating sampler: the
  difference of the velocities at the interval's ends over its length), so
  velocity steps such as a hydraulic shock are measured exactly, without
  aliasing.

Times are the sensors' own clock: ``t_sensor = t_true + clock_offset_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from .._errors import OptivibError

__all__ = ["BoomMotion", "solve_joint_step", "sensor_recordings", "G_M_S2"]

G_M_S2 = 9.80665


def solve_joint_step(chain, q0_rad, dp_m, *, joints=None, n_iter: int = 30) -> np.ndarray:
    """Joint step ``dq`` with ``FK(q0 + dq) - FK(q0) = dp_m`` (least-norm, Gauss-Newton), rad.

    ``joints`` restricts the step to these joint indices (default: all).
    """
    q0 = np.asarray(q0_rad, float)
    dp = np.asarray(dp_m, float)
    idx = np.arange(q0.size) if joints is None else np.asarray(joints)
    p0 = chain.fk(q0[None]).position_m[0]
    dq = np.zeros_like(q0)
    for _ in range(n_iter):
        q = q0 + dq
        r = dp - (chain.fk(q[None]).position_m[0] - p0)
        if np.linalg.norm(r) < 1e-12:
            break
        h = 1e-7
        J = np.column_stack([(chain.fk((q + h * np.eye(q.size)[j])[None]).position_m[0]
                              - chain.fk((q - h * np.eye(q.size)[j])[None]).position_m[0]) / (2 * h) for j in idx])
        step = np.linalg.lstsq(J, r, rcond=None)[0]
        dq[idx] += step
    else:
        raise OptivibError(f"no joint step moves the TCP by {dp} m from this pose")
    return dq


@dataclass(frozen=True)
class BoomMotion:
    """Rigid joint motion plus world-frame vibration of the TCP.

    Attributes
    ----------
    chain : Chain
        The kinematic model.
    q0_rad, dq_rad : (n_joints,) ndarrays
        Start pose and joint step.
    t1_s, t2_s : float
        Start and end of the rigid motion (minimum jerk in joint space), s.
    vibration : callable
        ``t_s (n,) -> (n, 3)`` world displacement of the TCP, m.
    vibration_velocity : callable
        Its time derivative, ``(n, 3)`` m/s.
    more_moves : tuple of (t1_s, t2_s, dq_rad)
        Further start-stop moves, each minimum-jerk, added to the first.
    """

    chain: object
    q0_rad: np.ndarray
    dq_rad: np.ndarray
    t1_s: float
    t2_s: float
    vibration: Callable[[np.ndarray], np.ndarray]
    vibration_velocity: Callable[[np.ndarray], np.ndarray]
    more_moves: tuple = ()

    def _moves(self):
        return ((self.t1_s, self.t2_s, np.asarray(self.dq_rad, float)),
                *((float(a), float(b), np.asarray(d, float)) for a, b, d in self.more_moves))

    @staticmethod
    def _s(t, t1, t2):
        u = np.clip((np.asarray(t, float) - t1) / (t2 - t1), 0.0, 1.0)
        return 10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5

    @staticmethod
    def _ds(t, t1, t2):
        T = t2 - t1
        u = (np.asarray(t, float) - t1) / T
        inside = (u > 0) & (u < 1)
        return np.where(inside, (30 * u ** 2 - 60 * u ** 3 + 30 * u ** 4) / T, 0.0)

    def joints(self, t_s) -> np.ndarray:
        """Joint angles ``(n, n_joints)``, rad."""
        t = np.asarray(t_s, float)
        return self.q0_rad[None] + sum(self._s(t, a, b)[:, None] * d[None] for a, b, d in self._moves())

    def joint_rates(self, t_s) -> np.ndarray:
        """Joint rates ``(n, n_joints)``, rad/s."""
        t = np.asarray(t_s, float)
        return sum(self._ds(t, a, b)[:, None] * d[None] for a, b, d in self._moves())

    def rigid_m(self, t_s) -> np.ndarray:
        """Rigid TCP position (world), ``(n, 3)`` m."""
        return self.chain.fk(self.joints(t_s)).position_m

    def position_m(self, t_s) -> np.ndarray:
        """TCP position: rigid plus vibration, ``(n, 3)`` m."""
        return self.rigid_m(t_s) + self.vibration(np.asarray(t_s, float))

    def velocity_m_s(self, t_s) -> np.ndarray:
        """TCP velocity ``(n, 3)`` m/s: rigid part by the chain rule (central differences of FK in q)."""
        t = np.asarray(t_s, float)
        q, qd = self.joints(t), self.joint_rates(t)
        h = 1e-6
        # d/dt FK(q(t)) = dFK/dq q'(t): a central difference along q'
        dpos = (self.chain.fk(q + h * qd).position_m - self.chain.fk(q - h * qd).position_m) / (2 * h)
        return dpos + self.vibration_velocity(t)

    def link_rotation(self, t_s, link: int = -1) -> np.ndarray:
        """Orientation ``(n, 3, 3)`` (world <- link) of a link frame of the chain."""
        return self.chain.frames(self.joints(t_s))[:, link, :3, :3]


def sensor_recordings(motion: BoomMotion, t0_s: float, t1_s: float, *, encoder_rate_hz: float = 1000.0,
                      imu_rate_hz: float = 500.0, encoder_noise_rad: float = math.radians(0.002),
                      accel_noise_m_s2: float = 0.02, accel_bias_m_s2=(0.03, -0.02, 0.05),
                      mount=np.eye(3), imu_link: int = -1, clock_offset_s: float = 0.0, seed: int = 0) -> dict:
    """Encoder and IMU recordings of ``motion`` over true times ``t0_s..t1_s``.

    Returns a dict with ``encoders`` (``t_s`` (n,), ``q_rad`` (n, n_joints)) and
    ``imu`` (``t_s`` (m,), ``f_m_s2`` (m, 3) specific force in the IMU axes),
    each timestamped on the sensor clock (``t_true + clock_offset_s``), and
    the truth at the IMU times (``a_world_m_s2``, ``R_world_imu``).
    """
    rng = np.random.default_rng([seed, 7])
    te = np.arange(t0_s, t1_s, 1.0 / encoder_rate_hz)
    q = motion.joints(te) + rng.normal(0.0, encoder_noise_rad, (te.size, motion.q0_rad.size))
    dt = 1.0 / imu_rate_hz
    ti = np.arange(t0_s, t1_s, dt)
    # mean acceleration over each sampling interval, exactly: velocity difference over the interval
    a_world = (motion.velocity_m_s(ti + dt / 2) - motion.velocity_m_s(ti - dt / 2)) / dt
    R = motion.link_rotation(ti, imu_link) @ np.asarray(mount, float)
    f = np.einsum("nji,nj->ni", R, a_world + np.array([0.0, 0.0, G_M_S2]))
    f = f + np.asarray(accel_bias_m_s2, float)[None] + rng.normal(0.0, accel_noise_m_s2, f.shape)
    return {"encoders": {"t_s": te + clock_offset_s, "q_rad": q},
            "imu": {"t_s": ti + clock_offset_s, "f_m_s2": f, "a_world_m_s2": a_world, "R_world_imu": R},
            "clock_offset_s": clock_offset_s}
