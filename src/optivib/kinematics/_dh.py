"""Denavit-Hartenberg serial chains: model files, vectorised forward kinematics, joint limits.

Conventions
-----------
*Standard* D-H (Denavit-Hartenberg; Yang et al. Table 1, Mäkinen et al. Eq. 2)::

    T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i)

*Modified* D-H (Craig)::

    T_i = Rx(alpha_{i-1}) Tx(a_{i-1}) Rz(theta_i) Tz(d_i)

so in a modified chain the ``a`` and ``alpha`` of link ``i`` are the values
of row ``i`` of a Craig table (they belong to the *previous* axis).  For a
revolute joint ``theta_i = theta_offset_i + q_i`` and ``d_i`` is constant;
for a prismatic joint ``d_i = d_offset_i + q_i`` and ``theta_i`` is the
constant ``theta_offset_i``.  The TCP pose in the world frame is::

    T_world_tcp = base @ T_1 @ ... @ T_n @ tool

Model file (YAML)
-----------------
::

    name: concrete-pump            # required
    description: "..."             # optional
    convention: standard           # required: standard | modified
    world_frame: boom_base         # optional (default "base"): name of the frame base maps into
    units: {length: mm, angle: deg}  # required: length mm | m, angle deg | rad
    base:                          # optional: world <- frame 0 (default identity)
      translation: [0, 0, 0]       #   in units.length (default 0)
      rpy_deg: [0, 0, 0]           #   roll, pitch, yaw about the fixed x, y, z axes: Rz(yaw) Ry(pitch) Rx(roll)
      # matrix: [[1, 0, 0], [0, 1, 0], [0, 0, 1]]   #   or a 3x3 rotation (rows), orthonormal, det +1 (1e-6)
    tool:                          # optional: last link frame -> TCP, same keys as base
      translation: [0, 0, 0]
    links:                         # required, in order from the base
      - name: phi0                 #   joint name = encoder column name
        type: revolute             #   revolute | prismatic
        theta_offset: 0            #   units.angle (optional, default 0)
        d: 2100                    #   units.length
        a: 0                       #   units.length
        alpha: 90                  #   units.angle
        limits: [-90, 90]          #   of the joint variable q: units.angle (revolute) or
                                   #   units.length (prismatic); null or absent: none

Unknown keys are errors (a misspelt key would otherwise be ignored).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path

import numpy as np

from .._errors import OptivibError

__all__ = ["Link", "Chain", "Poses", "load_model", "concrete_pump_closed_form", "PRESETS",
           "LIMIT_TOL", "ORTHONORMAL_TOL"]

#: preset name -> file in ``optivib/kinematics/models``
PRESETS: dict[str, str] = {"concrete-pump": "concrete-pump.yaml", "crane-6dof": "crane-6dof.yaml"}

#: a joint value counts as beyond its limit only when it is more than this outside (rad or m):
#: a value read as exactly the limit (e.g. 88 deg) must not be flagged for a rounding difference
LIMIT_TOL = 1e-9

#: tolerance on ``|R^T R - I|`` and ``|det R - 1|`` of a rotation matrix given in a model file
ORTHONORMAL_TOL = 1e-6

KINDS = ("revolute", "prismatic")
CONVENTIONS = ("standard", "modified")
_LENGTH = {"mm": 1e-3, "m": 1.0}
_ANGLE = {"deg": math.pi / 180.0, "rad": 1.0}
_TOP_KEYS = ("name", "description", "convention", "world_frame", "units", "base", "tool", "links")
_LINK_KEYS = ("name", "type", "theta_offset", "d", "a", "alpha", "limits")
_TRANSFORM_KEYS = ("translation", "rpy_deg", "matrix")


# ---------------------------------------------------------------------------
# data types


@dataclass(frozen=True)
class Link:
    """One joint and the link after it, D-H parameters in SI units.

    Attributes
    ----------
    name : str
        Joint name (the encoder column of its joint value).
    kind : str
        ``"revolute"`` (joint value = angle added to ``theta_offset_rad``) or
        ``"prismatic"`` (joint value = length added to ``d_m``).
    theta_offset_rad, d_m, a_m, alpha_rad : float
        D-H parameters; ``a_m``, ``alpha_rad`` of the previous axis in a
        modified (Craig) chain.
    limits : (float, float) or None
        ``(lo, hi)`` of the joint value, rad (revolute) or m (prismatic);
        ``None`` for none.  Infinite bounds are allowed.
    """

    name: str
    kind: str = "revolute"
    theta_offset_rad: float = 0.0
    d_m: float = 0.0
    a_m: float = 0.0
    alpha_rad: float = 0.0
    limits: tuple[float, float] | None = None

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.strip():
            raise OptivibError(f"Link.name: expected a non-empty string, got {self.name!r}")
        if self.kind not in KINDS:
            raise OptivibError(f"link {self.name!r}: kind {self.kind!r}: expected one of {', '.join(KINDS)}")
        for key in ("theta_offset_rad", "d_m", "a_m", "alpha_rad"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) \
                    or not math.isfinite(v):
                raise OptivibError(f"link {self.name!r}: {key}: expected a finite number, got {v!r}")
            object.__setattr__(self, key, float(v))
        if self.limits is not None:
            try:
                lo, hi = (float(v) for v in self.limits)
            except (TypeError, ValueError):
                raise OptivibError(f"link {self.name!r}: limits: expected (lo, hi) or None, "
                                   f"got {self.limits!r}") from None
            if math.isnan(lo) or math.isnan(hi) or lo > hi:
                raise OptivibError(f"link {self.name!r}: limits ({lo:g}, {hi:g}): expected lo <= hi")
            object.__setattr__(self, "limits", (lo, hi))


@dataclass(frozen=True, eq=False)
class Poses:
    """Poses of ``n`` samples, e.g. the TCP from :meth:`Chain.fk`.

    Attributes
    ----------
    T : (n, 4, 4) ndarray
        Homogeneous transforms world <- frame (read-only); NaN where a joint
        value was NaN.
    within_limits : (n,) bool ndarray
        True where no joint is beyond its limits.
    violations : (n, n_joints) bool ndarray
        True where that joint of that sample is beyond its limits (by more
        than :data:`LIMIT_TOL`).  A NaN joint value is not a violation.
    joint_names : tuple of str
        Names of the columns of ``violations``.
    """

    T: np.ndarray
    within_limits: np.ndarray
    violations: np.ndarray
    joint_names: tuple[str, ...] = ()

    def __len__(self) -> int:
        return self.T.shape[0]

    @property
    def position_m(self) -> np.ndarray:
        """(n, 3) origin of the frame in the world frame, m."""
        return self.T[:, :3, 3]

    @property
    def rotation_matrix(self) -> np.ndarray:
        """(n, 3, 3) rotation frame -> world (its columns are the frame's axes in the world frame)."""
        return self.T[:, :3, :3]

    @cached_property
    def quaternion_xyzw(self) -> np.ndarray:
        """(n, 4) unit quaternion (x, y, z, w) of the rotation frame -> world, scalar last, ``w >= 0``.

        Converted with :meth:`scipy.spatial.transform.Rotation.from_matrix`;
        NaN rows where the pose is NaN.
        """
        from scipy.spatial.transform import Rotation

        R = self.T[:, :3, :3]
        q = np.full((R.shape[0], 4), np.nan)
        ok = np.isfinite(R).all(axis=(1, 2))
        if ok.any():
            q[ok] = Rotation.from_matrix(R[ok]).as_quat(canonical=True)
        q.setflags(write=False)
        return q

    def violated(self) -> list[str]:
        """Per sample, the names of the violated joints joined by ``;`` (empty string if none)."""
        names = np.asarray(self.joint_names, dtype=object)
        return [";".join(names[row]) for row in self.violations]


def _identity() -> np.ndarray:
    return np.eye(4)


@dataclass(frozen=True, eq=False)
class Chain:
    """A serial chain of D-H links with a base and a tool transform.

    Attributes
    ----------
    name : str
        Model name, e.g. ``"concrete-pump"``.
    links : tuple of Link
        From the base to the tip.
    convention : str
        ``"standard"`` (``Rz Tz Tx Rx``) or ``"modified"`` (Craig, ``Rx Tx Rz Tz``).
    base : (4, 4) ndarray
        World <- frame 0 (rigid; read-only).
    tool : (4, 4) ndarray
        Last link frame -> TCP (rigid; read-only).
    world_frame : str
        Name of the frame ``base`` maps into.
    description : str
        Free text (source of the parameters).

    Examples
    --------
    >>> import numpy as np
    >>> boom = Chain.preset("concrete-pump")
    >>> boom.joint_names
    ('phi0', 'phi1', 'phi2', 'phi3')
    >>> tcp = boom.fk(np.deg2rad([0.0, 0.0, 0.0, 0.0]))   # boom stretched out horizontally
    >>> np.round(tcp.position_m, 6)
    array([[12.95,  0.  ,  2.1 ]])
    >>> bool(tcp.within_limits[0])
    True
    """

    name: str
    links: tuple[Link, ...]
    convention: str = "standard"
    base: np.ndarray = field(default_factory=_identity)
    tool: np.ndarray = field(default_factory=_identity)
    world_frame: str = "base"
    description: str = ""

    def __post_init__(self):
        links = tuple(self.links)
        if not links or not all(isinstance(lk, Link) for lk in links):
            raise OptivibError(f"chain {self.name!r}: links: expected a non-empty sequence of Link")
        names = [lk.name for lk in links]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise OptivibError(f"chain {self.name!r}: joint name {dup[0]!r} used twice; expected unique names")
        if self.convention not in CONVENTIONS:
            raise OptivibError(f"chain {self.name!r}: convention {self.convention!r}: expected one of "
                               f"{', '.join(CONVENTIONS)}")
        object.__setattr__(self, "links", links)
        for key in ("base", "tool"):
            T = _checked_transform(getattr(self, key), f"chain {self.name!r}: {key}")
            object.__setattr__(self, key, T)

    # -- properties ----------------------------------------------------------
    @property
    def joint_names(self) -> tuple[str, ...]:
        """Names of the joints, base to tip."""
        return tuple(lk.name for lk in self.links)

    @property
    def n_joints(self) -> int:
        return len(self.links)

    @property
    def limits(self) -> np.ndarray:
        """(n_joints, 2) lower and upper joint limits, rad or m (+-inf where none)."""
        return np.array([lk.limits if lk.limits is not None else (-np.inf, np.inf) for lk in self.links],
                        dtype=float).reshape(-1, 2)

    # -- kinematics ----------------------------------------------------------
    def fk(self, q) -> Poses:
        """Forward kinematics: the TCP pose ``base @ T_1(q_1) ... T_n(q_n) @ tool``.

        Parameters
        ----------
        q : (n, n_joints) or (n_joints,) array_like
            Joint values, rad (revolute) or m (prismatic), columns in the
            order of :attr:`joint_names`.

        Returns
        -------
        Poses
            ``n`` poses (``n = 1`` for a 1-D ``q``) with the joint-limit flags.
        """
        q = self._joint_values(q)
        T = _compose(self, q, keep_frames=False)
        return self._poses(T, q)

    def frames(self, q) -> np.ndarray:
        """Every link frame in the world frame: ``(n, n_joints + 1, 4, 4)``.

        ``[:, 0]`` is ``base`` (frame 0), ``[:, i]`` is ``base @ T_1 ... T_i``
        (the frame of link ``i``, e.g. the one an IMU is fixed to); the tool
        transform is not applied (``fk(q).T == frames(q)[:, -1] @ tool``).
        Memory: ``n * (n_joints + 1) * 128`` bytes (0.6 GB for 10^6 samples
        of a 4-joint boom); process long records in slices.
        """
        q = self._joint_values(q)
        F = _compose(self, q, keep_frames=True)
        F.setflags(write=False)
        return F

    def violations(self, q) -> np.ndarray:
        """(n, n_joints) bool: joint value beyond its limits by more than :data:`LIMIT_TOL`.

        A NaN joint value is not a violation.
        """
        return self._violations(self._joint_values(q))

    def _violations(self, q: np.ndarray) -> np.ndarray:
        viol = np.zeros(q.shape, dtype=bool)
        for j, (lo, hi) in enumerate(self.limits):  # loop over joints, not samples
            if lo > -np.inf:
                viol[:, j] |= q[:, j] < lo - LIMIT_TOL
            if hi < np.inf:
                viol[:, j] |= q[:, j] > hi + LIMIT_TOL
        return viol

    def _poses(self, T: np.ndarray, q: np.ndarray) -> Poses:
        viol = self._violations(q)
        within = ~viol.any(axis=1)
        for a in (T, viol, within):
            a.setflags(write=False)
        return Poses(T=T, within_limits=within, violations=viol, joint_names=self.joint_names)

    def _joint_values(self, q) -> np.ndarray:
        try:
            a = np.asarray(q, dtype=float)
        except (TypeError, ValueError):
            raise OptivibError(f"q: expected numbers (joint values {', '.join(self.joint_names)})") from None
        if a.ndim == 1:
            a = a[None, :]
        if a.ndim != 2 or a.shape[1] != self.n_joints:
            raise OptivibError(f"q: expected shape (n, {self.n_joints}) or ({self.n_joints},) for joints "
                               f"{', '.join(self.joint_names)}, got {np.shape(q)}")
        return a

    # -- construction --------------------------------------------------------
    @classmethod
    def from_yaml(cls, path: str | os.PathLike) -> "Chain":
        """Read a model file (format in the module docstring of :mod:`optivib.kinematics._dh`).

        Raises
        ------
        OptivibError
            One line naming the file and the key: missing file, invalid YAML,
            missing or unknown keys, wrong types, an unknown joint type, unit
            or convention, limits with lo > hi, a base or tool rotation that is
            not orthonormal with det +1 (1e-6).
        """
        path = Path(path)
        if not path.is_file():
            raise OptivibError(f"{path}: kinematic model file not found")
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise OptivibError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
        return _chain_from_text(text, str(path))

    @classmethod
    def preset(cls, name: str) -> "Chain":
        """A model shipped with optivib: ``"concrete-pump"`` (Yang et al. Table 1) or ``"crane-6dof"``
        (the structure of Mäkinen et al. Table I with EXAMPLE lengths, not the real crane's)."""
        if name not in PRESETS:
            raise OptivibError(f"model {name!r}: unknown preset; expected one of {', '.join(PRESETS)} "
                               "or a YAML file")
        ref = resources.files("optivib.kinematics").joinpath("models", PRESETS[name])
        return _chain_from_text(ref.read_text(encoding="utf-8"), f"preset {name}")


def load_model(name_or_path: str | os.PathLike) -> Chain:
    """A :class:`Chain` from a preset name (``concrete-pump``, ``crane-6dof``) or a YAML model file.

    An existing file wins over a preset of the same name.

    Raises
    ------
    OptivibError
        Unknown name that is not a file either, or a bad model file (see
        :meth:`Chain.from_yaml`).
    """
    text = os.fspath(name_or_path)
    if os.path.isfile(text):
        return Chain.from_yaml(text)
    if text in PRESETS:
        return Chain.preset(text)
    if text.lower().endswith((".yaml", ".yml")) or os.sep in text or "/" in text:
        raise OptivibError(f"{text}: kinematic model file not found")
    raise OptivibError(f"model {text!r}: expected a preset ({', '.join(PRESETS)}) or a YAML model file")


def concrete_pump_closed_form(q_rad, a0: float = 0.0, a1: float = 5.5, a2: float = 3.75, a3: float = 3.7,
                              d0: float = 2.1) -> np.ndarray:
    """TCP position of the concrete-pump boom by Yang et al. Eq. 9 (closed form), m.

    ``x = c0 (a3 c123 + a2 c12 + a1 c1 + a0)``, ``y = s0 (...)``,
    ``z = a3 s123 + a2 s12 + a1 s1 + d0`` with ``c12 = cos(phi1 + phi2)`` etc.

    Parameters
    ----------
    q_rad : (n, 4) or (4,) array_like
        ``phi0, phi1, phi2, phi3``, rad.
    a0, a1, a2, a3, d0 : float
        Lengths, m (defaults: Table 1).

    Returns
    -------
    (n, 3) ndarray
        ``x, y, z``, m (``n = 1`` for a 1-D ``q_rad``).

    Examples
    --------
    >>> concrete_pump_closed_form([0.0, np.pi / 2, 0.0, 0.0]).round(6)
    array([[ 0.  ,  0.  , 15.05]])
    """
    q = np.asarray(q_rad, dtype=float)
    if q.ndim == 1:
        q = q[None, :]
    if q.ndim != 2 or q.shape[1] != 4:
        raise OptivibError(f"q_rad: expected shape (n, 4) or (4,) (phi0..phi3), got {np.shape(q_rad)}")
    p0, p1, p2, p3 = q.T
    s1, s12, s123 = np.sin(p1), np.sin(p1 + p2), np.sin(p1 + p2 + p3)
    r = a3 * np.cos(p1 + p2 + p3) + a2 * np.cos(p1 + p2) + a1 * np.cos(p1) + a0
    return np.stack([np.cos(p0) * r, np.sin(p0) * r, a3 * s123 + a2 * s12 + a1 * s1 + d0], axis=1)


# ---------------------------------------------------------------------------
# forward kinematics


#: samples per block of :func:`_compose`: the working arrays of a block stay in the CPU cache
_BLOCK = 4096


def _compose(chain: Chain, q: np.ndarray, keep_frames: bool) -> np.ndarray:
    """``base @ T_1 ... T_n`` (and ``@ tool`` unless ``keep_frames``) for every sample.

    The accumulated transform is kept as its three axis columns and origin,
    each a (3, m) array; right-multiplying by an elementary transform only
    mixes these columns (``R Rz(t)``: x' = c x + s y, y' = c y - s x;
    ``Tz(d)``: p += d z; ...), which is a few element-wise operations per
    link instead of an (n, 4, 4) matrix product.  The samples are processed
    in blocks of :data:`_BLOCK` (a loop over blocks, not samples) so that the
    temporaries stay in the cache.
    """
    n = q.shape[0]
    out = np.empty((n, chain.n_joints + 1, 4, 4) if keep_frames else (n, 4, 4))
    out[..., 3, :] = (0.0, 0.0, 0.0, 1.0)
    tool = None if keep_frames or np.array_equal(chain.tool, np.eye(4)) else chain.tool
    links = [(lk.kind == "revolute", lk.theta_offset_rad, lk.d_m, lk.a_m, lk.alpha_rad,
              math.cos(lk.alpha_rad), math.sin(lk.alpha_rad)) for lk in chain.links]
    standard = chain.convention == "standard"
    R0, p0 = chain.base[:3, :3], chain.base[:3, 3]
    for start in range(0, n, _BLOCK):
        sl = slice(start, min(n, start + _BLOCK))
        qb = q[sl]
        m = qb.shape[0]
        x = np.repeat(R0[:, 0:1], m, axis=1)
        y = np.repeat(R0[:, 1:2], m, axis=1)
        z = np.repeat(R0[:, 2:3], m, axis=1)
        p = np.repeat(p0[:, None], m, axis=1)
        if keep_frames:
            _store(out[sl, 0], x, y, z, p)
        for i, (revolute, theta0, d0, a, alpha, ca, sa) in enumerate(links):
            if revolute:
                theta = qb[:, i] + theta0 if theta0 != 0.0 else qb[:, i]
                c, s = np.cos(theta), np.sin(theta)
                d = d0
            else:
                c, s = math.cos(theta0), math.sin(theta0)
                d = qb[:, i] + d0
            if standard:  # Rz(theta) Tz(d) Tx(a) Rx(alpha)
                x, y = c * x + s * y, c * y - s * x
                p = _axpy(p, d, z)
                p = _axpy(p, a, x)
                if alpha != 0.0:
                    y, z = ca * y + sa * z, ca * z - sa * y
            else:  # Rx(alpha) Tx(a) Rz(theta) Tz(d)
                if alpha != 0.0:
                    y, z = ca * y + sa * z, ca * z - sa * y
                p = _axpy(p, a, x)
                x, y = c * x + s * y, c * y - s * x
                p = _axpy(p, d, z)
            if keep_frames:
                _store(out[sl, i + 1], x, y, z, p)
        if not keep_frames:
            if tool is not None:
                Rt, pt = tool[:3, :3], tool[:3, 3]
                p = p + x * pt[0] + y * pt[1] + z * pt[2]
                x, y, z = (x * Rt[0, j] + y * Rt[1, j] + z * Rt[2, j] for j in range(3))
            _store(out[sl], x, y, z, p)
    return out


def _axpy(p: np.ndarray, a, v: np.ndarray) -> np.ndarray:
    """``p + a * v`` (``a`` a scalar or an (n,) array); skips an exact scalar zero."""
    if np.ndim(a) == 0:
        return p if a == 0.0 else p + a * v
    return p + a * v


def _store(T: np.ndarray, x, y, z, p) -> None:
    T[:, :3, 0] = x.T
    T[:, :3, 1] = y.T
    T[:, :3, 2] = z.T
    T[:, :3, 3] = p.T


# ---------------------------------------------------------------------------
# transforms and the model file


def _checked_transform(T, what: str) -> np.ndarray:
    try:
        a = np.array(T, dtype=float)
    except (TypeError, ValueError):
        raise OptivibError(f"{what}: expected a 4x4 homogeneous transform") from None
    if a.shape != (4, 4) or not np.isfinite(a).all():
        raise OptivibError(f"{what}: expected a finite 4x4 homogeneous transform, got shape {a.shape}")
    if not np.allclose(a[3], (0.0, 0.0, 0.0, 1.0), rtol=0.0, atol=1e-12):
        raise OptivibError(f"{what}: last row must be [0, 0, 0, 1], got {a[3].tolist()}")
    a[3] = (0.0, 0.0, 0.0, 1.0)
    a[:3, :3] = _checked_rotation(a[:3, :3], what)
    a.setflags(write=False)
    return a


def _checked_rotation(R: np.ndarray, what: str) -> np.ndarray:
    orth = float(np.max(np.abs(R.T @ R - np.eye(3))))
    if orth > ORTHONORMAL_TOL:
        raise OptivibError(f"{what}: rotation is not orthonormal (max |R^T R - I| = {orth:.3g} > "
                           f"{ORTHONORMAL_TOL:g}); give more digits or use rpy_deg")
    det = float(np.linalg.det(R))
    if abs(det - 1.0) > ORTHONORMAL_TOL:
        raise OptivibError(f"{what}: rotation has determinant {det:.6g}, expected +1 (a reflection, not a rotation)")
    if orth <= 1e-15:  # already a rotation to rounding (e.g. the identity): keep it bit for bit
        return R
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt  # exactly on SO(3)


def _chain_from_text(text: str, source: str) -> Chain:
    from ..io._yamlfile import parse_yaml

    data = parse_yaml(text, source)
    if not isinstance(data, dict):
        raise OptivibError(f"{source}: expected a mapping with keys name, convention, units, links "
                           "(see optivib.kinematics)")
    _no_unknown(data, _TOP_KEYS, source, "")
    name = _string(data, "name", source, required=True)
    description = _string(data, "description", source, default="")
    world_frame = _string(data, "world_frame", source, default="base")
    convention = _choice(data, "convention", CONVENTIONS, source)
    units = _required(data, "units", source, "a mapping {length: mm|m, angle: deg|rad}")
    if not isinstance(units, dict):
        raise OptivibError(f"{source}: key 'units': expected a mapping {{length: mm|m, angle: deg|rad}}, "
                           f"got {units!r}")
    _no_unknown(units, ("length", "angle"), source, "units.")
    length = _LENGTH[_choice(units, "length", tuple(_LENGTH), source, prefix="units.")]
    angle = _ANGLE[_choice(units, "angle", tuple(_ANGLE), source, prefix="units.")]
    base = _transform(data.get("base"), "base", length, source)
    tool = _transform(data.get("tool"), "tool", length, source)
    raw_links = _required(data, "links", source, "a list of links")
    if not isinstance(raw_links, list) or not raw_links:
        raise OptivibError(f"{source}: key 'links': expected a non-empty list of links, got {raw_links!r}")
    links, seen = [], set()
    for i, item in enumerate(raw_links):
        key = f"links[{i}]"
        if not isinstance(item, dict):
            raise OptivibError(f"{source}: {key}: expected a mapping with name, type, d, a, alpha, "
                               f"got {item!r}")
        _no_unknown(item, _LINK_KEYS, source, f"{key}.")
        jname = _string(item, "name", source, required=True, prefix=f"{key}.")
        if jname in seen:
            raise OptivibError(f"{source}: {key}.name: joint name {jname!r} used twice; expected unique names")
        seen.add(jname)
        kind = _choice(item, "type", KINDS, source, prefix=f"{key}.")
        theta = _number(item, "theta_offset", source, f"{key}.", default=0.0) * angle
        d = _number(item, "d", source, f"{key}.") * length
        a = _number(item, "a", source, f"{key}.") * length
        alpha = _number(item, "alpha", source, f"{key}.") * angle
        limits = _limits(item.get("limits"), f"{key}.limits", angle if kind == "revolute" else length, source)
        links.append(Link(jname, kind, theta, d, a, alpha, limits))
    return Chain(name=name, links=tuple(links), convention=convention, base=base, tool=tool,
                 world_frame=world_frame, description=description)


def _no_unknown(d: dict, allowed: tuple[str, ...], source: str, prefix: str) -> None:
    for k in d:
        if k not in allowed:
            raise OptivibError(f"{source}: unknown key '{prefix}{k}' (expected {', '.join(allowed)})")


def _required(d: dict, key: str, source: str, what: str, prefix: str = ""):
    if key not in d or d[key] is None:
        raise OptivibError(f"{source}: key '{prefix}{key}' missing (expected {what})")
    return d[key]


def _string(d: dict, key: str, source: str, required: bool = False, default: str = "", prefix: str = "") -> str:
    if required:
        v = _required(d, key, source, "a non-empty string", prefix)
    else:
        v = d.get(key, default)
        if v is None:
            v = default
    if not isinstance(v, str) or (required and not v.strip()):
        raise OptivibError(f"{source}: key '{prefix}{key}': expected a {'non-empty ' if required else ''}string, "
                           f"got {v!r}")
    return v


def _choice(d: dict, key: str, choices: tuple[str, ...], source: str, prefix: str = "") -> str:
    v = _required(d, key, source, " | ".join(choices), prefix)
    if v not in choices:
        raise OptivibError(f"{source}: key '{prefix}{key}': {v!r} is not one of {', '.join(choices)}")
    return v


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _number(d: dict, key: str, source: str, prefix: str, default: float | None = None) -> float:
    if default is not None and d.get(key) is None:
        return default
    v = _required(d, key, source, "a number", prefix)
    if not _is_number(v) or not math.isfinite(v):
        raise OptivibError(f"{source}: key '{prefix}{key}': expected a finite number, got {v!r}")
    return float(v)


def _limits(v, key: str, scale: float, source: str) -> tuple[float, float] | None:
    if v is None:
        return None
    if not isinstance(v, list) or len(v) != 2 or not all(_is_number(x) and not math.isnan(x) for x in v):
        raise OptivibError(f"{source}: key '{key}': expected [lo, hi] (two numbers, .inf allowed) or null, "
                           f"got {v!r}")
    lo, hi = float(v[0]), float(v[1])
    if lo > hi:
        raise OptivibError(f"{source}: key '{key}': [{lo:g}, {hi:g}]: expected lo <= hi")
    return lo * scale, hi * scale


def _vector(v, key: str, n: int, source: str) -> np.ndarray:
    if not isinstance(v, list) or len(v) != n or not all(_is_number(x) and math.isfinite(x) for x in v):
        raise OptivibError(f"{source}: key '{key}': expected a list of {n} finite numbers, got {v!r}")
    return np.array(v, dtype=float)


def _transform(v, key: str, length: float, source: str) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    if v is None:
        return T
    if not isinstance(v, dict):
        raise OptivibError(f"{source}: key '{key}': expected a mapping with translation and rpy_deg or matrix, "
                           f"got {v!r}")
    _no_unknown(v, _TRANSFORM_KEYS, source, f"{key}.")
    if "rpy_deg" in v and "matrix" in v:
        raise OptivibError(f"{source}: key '{key}': give the rotation as rpy_deg or as matrix, not both")
    if v.get("translation") is not None:
        T[:3, 3] = _vector(v["translation"], f"{key}.translation", 3, source) * length
    if v.get("rpy_deg") is not None:
        rpy = _vector(v["rpy_deg"], f"{key}.rpy_deg", 3, source)
        T[:3, :3] = Rotation.from_euler("xyz", rpy, degrees=True).as_matrix()
    elif v.get("matrix") is not None:
        m = v["matrix"]
        if not isinstance(m, list) or len(m) != 3:
            raise OptivibError(f"{source}: key '{key}.matrix': expected 3 rows of 3 numbers, got {m!r}")
        R = np.array([_vector(row, f"{key}.matrix[{r}]", 3, source) for r, row in enumerate(m)])
        T[:3, :3] = _checked_rotation(R, f"{source}: key '{key}.matrix'")
    return T
