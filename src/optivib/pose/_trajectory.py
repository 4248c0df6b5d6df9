"""A 6-DOF pose trajectory: time, position, orientation, validity and (optionally) covariance.

Conventions used everywhere in :mod:`optivib.pose`:

* quaternions are **scalar-last** ``(qx, qy, qz, qw)`` (SciPy's
  :class:`~scipy.spatial.transform.Rotation` order and the TUM format's);
* a pose ``(p, q)`` maps body coordinates into the frame named by
  ``Trajectory.frame``: ``x_frame = R(q) x_body + p``;
* positions in m, angles in rad inside; the 6-DOF vector order is
  ``(x, y, z, rx, ry, rz)`` with ``r`` a rotation vector, and a covariance
  ``(6, 6)`` is that of ``(dp, dr)`` with ``dr`` a small rotation applied in
  the frame (``R = exp([dr]x) R_hat``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._errors import OptivibError

__all__ = ["Trajectory"]

#: a quaternion whose norm differs from 1 by more than this is not a rotation (data error)
QUAT_NORM_TOL = 1e-3


def _ro(a, dtype=float):
    a = np.array(a, dtype=dtype)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class Trajectory:
    """Poses of one source over time.

    Attributes
    ----------
    t_s : (n,) ndarray
        Times, s, strictly increasing.
    position_m : (n, 3) ndarray
        Positions in ``frame``, m (NaN where invalid).
    quat_xyzw : (n, 4) ndarray
        Unit quaternions, scalar last (NaN where invalid).
    valid : (n,) bool ndarray
    reason : (n,) ndarray of str
        ``"ok"`` or why the sample is invalid.
    frame : str
        Frame the poses are expressed in (e.g. ``"world"``, ``"slam_map"``, ``"camera"``).
    name : str
        Source name (``"slam"``, ``"marker"``, ``"reference"``).
    cov : (n, 6, 6) ndarray or None
        Pose covariance (module docstring), m^2 / rad^2.
    """

    t_s: np.ndarray
    position_m: np.ndarray
    quat_xyzw: np.ndarray
    valid: np.ndarray
    reason: np.ndarray
    frame: str = "world"
    name: str = ""
    cov: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        t = np.asarray(self.t_s, float).reshape(-1)
        n = t.size
        p = np.asarray(self.position_m, float).reshape(n, 3)
        q = np.asarray(self.quat_xyzw, float).reshape(n, 4)
        v = np.asarray(self.valid, bool).reshape(n)
        r = np.asarray(self.reason, dtype=object).reshape(n).astype(str)
        if n and np.any(np.diff(t) <= 0):
            k = int(np.flatnonzero(np.diff(t) <= 0)[0])
            raise OptivibError(f"trajectory {self.name or '?'}: times not strictly increasing at sample {k + 1} "
                               f"({t[k]:.9g} s then {t[k + 1]:.9g} s)")
        if self.cov is not None:
            c = np.asarray(self.cov, float).reshape(n, 6, 6)
            object.__setattr__(self, "cov", _ro(c))
        object.__setattr__(self, "t_s", _ro(t))
        object.__setattr__(self, "position_m", _ro(p))
        object.__setattr__(self, "quat_xyzw", _ro(q))
        object.__setattr__(self, "valid", _ro(v, bool))
        object.__setattr__(self, "reason", _ro(r, object))

    @classmethod
    def from_arrays(cls, t_s, position_m, quat_xyzw, *, valid=None, frame: str = "world", name: str = "",
                    cov=None, normalise: bool = True) -> "Trajectory":
        """Build a trajectory, checking the quaternions: a non-finite one or one whose norm is off by more
        than :data:`QUAT_NORM_TOL` makes its sample invalid (``"non_unit_quaternion"``); the others are
        normalised."""
        t = np.asarray(t_s, float).reshape(-1)
        n = t.size
        p = np.array(position_m, float).reshape(n, 3)
        q = np.array(quat_xyzw, float).reshape(n, 4)
        ok = np.ones(n, bool) if valid is None else np.array(valid, bool).reshape(n)
        reason = np.where(ok, "ok", "invalid").astype(object)
        finite = np.all(np.isfinite(p), axis=1) & np.all(np.isfinite(q), axis=1)
        reason[ok & ~finite] = "not_finite"
        ok &= finite
        norm = np.linalg.norm(np.where(np.isfinite(q), q, 0.0), axis=1)
        bad = ok & (np.abs(norm - 1.0) > QUAT_NORM_TOL)
        reason[bad] = "non_unit_quaternion"
        ok &= ~bad
        if normalise:
            q[ok] = q[ok] / norm[ok, None]
        p[~ok] = np.nan
        q[~ok] = np.nan
        return cls(t_s=t, position_m=p, quat_xyzw=q, valid=ok, reason=reason, frame=frame, name=name, cov=cov)

    @property
    def n(self) -> int:
        return int(self.t_s.size)

    def rotation(self):
        """:class:`scipy.spatial.transform.Rotation` of the valid samples (in their order)."""
        from scipy.spatial.transform import Rotation

        return Rotation.from_quat(self.quat_xyzw[self.valid])

    def rotvec(self) -> np.ndarray:
        """Rotation vectors ``(n, 3)``, rad (NaN where invalid)."""
        out = np.full((self.n, 3), np.nan)
        if self.valid.any():
            out[self.valid] = self.rotation().as_rotvec()
        return out

    def euler_deg(self, seq: str = "xyz") -> np.ndarray:
        """Euler angles ``(n, 3)`` in degrees for SciPy's ``seq`` (lower case: extrinsic), NaN where invalid."""
        out = np.full((self.n, 3), np.nan)
        if self.valid.any():
            out[self.valid] = self.rotation().as_euler(seq, degrees=True)
        return out

    def select(self, mask) -> "Trajectory":
        """The samples where ``mask`` is True (a boolean array or an index array)."""
        m = np.asarray(mask)
        cov = None if self.cov is None else self.cov[m]
        return Trajectory(t_s=self.t_s[m], position_m=self.position_m[m], quat_xyzw=self.quat_xyzw[m],
                          valid=self.valid[m], reason=self.reason[m], frame=self.frame, name=self.name, cov=cov,
                          meta=dict(self.meta))

    def transformed(self, R, t, scale: float = 1.0, *, frame: str | None = None) -> "Trajectory":
        """Poses mapped by the similarity ``x' = s R x + t`` into another frame.

        Positions become ``s R p + t`` and orientations ``R q``; a covariance is
        rotated (and its position block scaled by ``s^2``).
        """
        from scipy.spatial.transform import Rotation

        R = np.asarray(R, float).reshape(3, 3)
        t = np.asarray(t, float).reshape(3)
        p = scale * self.position_m @ R.T + t
        q = np.full_like(self.quat_xyzw, np.nan)
        if self.valid.any():
            q[self.valid] = (Rotation.from_matrix(R) * self.rotation()).as_quat()
        cov = None
        if self.cov is not None:
            J = np.zeros((6, 6))
            J[:3, :3] = scale * R
            J[3:, 3:] = R
            cov = J @ self.cov @ J.T
        return Trajectory(t_s=self.t_s, position_m=p, quat_xyzw=q, valid=self.valid, reason=self.reason,
                          frame=self.frame if frame is None else frame, name=self.name, cov=cov,
                          meta=dict(self.meta))

    def shifted(self, dt_s: float) -> "Trajectory":
        """The same poses with times ``t + dt_s`` (a clock offset)."""
        import dataclasses

        return dataclasses.replace(self, t_s=self.t_s + float(dt_s))
