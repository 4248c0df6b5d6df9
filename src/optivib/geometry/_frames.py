"""Camera -> world (structure) frame: the ``frame.yaml`` extrinsics and rigid transforms with covariance.

``frame.yaml`` (read with :meth:`Extrinsics.from_yaml`, plain YAML)::

    world_frame: boom                 # required: name of the target frame
    camera_frame: camera              # optional, default "camera"
    # the rotation camera -> world, exactly one of:
    R_world_cam: [[1, 0, 0], [0, 0, 1], [0, -1, 0]]   # 3x3, rows; orthonormal, det +1 (1e-6)
    rotvec_world_cam_rad: [0.0, 0.0, 1.5708]           # rotation vector, rad
    euler_world_cam_deg: {seq: "xyz", angles: [90, 0, 0]}  # scipy Rotation.from_euler, degrees
    t_world_cam_mm: [0.0, -2500.0, 800.0]             # required: camera origin in the world frame, mm

so that ``p_world = R_world_cam @ p_cam + t_world_cam``.  In ``euler``, a
lower-case ``seq`` means rotations about the fixed (extrinsic) axes, upper
case about the moving (intrinsic) axes, as in
:meth:`scipy.spatial.transform.Rotation.from_euler`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._errors import OptivibError

__all__ = ["Extrinsics", "to_world", "to_camera", "displacement_to_world", "image_displacement_to_world"]

#: tolerance on ``|R^T R - I|`` and ``|det R - 1|`` for a rotation matrix read from a file
ORTHONORMAL_TOL = 1e-6

_ROTATION_KEYS = ("R_world_cam", "rotvec_world_cam_rad", "euler_world_cam_deg")
_KEYS = ("world_frame", "camera_frame", "t_world_cam_mm") + _ROTATION_KEYS


def _rotation_deviation(R: np.ndarray) -> tuple[float, float]:
    return float(np.max(np.abs(R.T @ R - np.eye(3)))), float(abs(np.linalg.det(R) - 1.0))


def _nearest_rotation(R: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


@dataclass(frozen=True)
class Extrinsics:
    """Rigid transform camera -> world: ``p_world = R_world_cam @ p_cam + t_world_cam_m``.

    Attributes
    ----------
    R_world_cam : (3, 3) ndarray
        Rotation camera -> world; its columns are the camera axes expressed in
        the world frame.  Checked orthonormal with ``det = +1`` to 1e-6 and then
        projected exactly onto SO(3).
    t_world_cam_m : (3,) ndarray
        Camera origin (optical centre) in the world frame, m.
    world_frame : str
        Name of the world frame, e.g. ``"boom"``.
    camera_frame : str
        Name of the camera frame, ``"camera"`` by default.

    Raises
    ------
    OptivibError
        If the rotation is not a rotation matrix or the shapes are wrong.

    Examples
    --------
    >>> import numpy as np
    >>> ext = Extrinsics(np.eye(3), np.array([0.0, 0.0, 1.0]), "boom")
    >>> ext.T_world_cam[:3, 3].tolist()
    [0.0, 0.0, 1.0]
    """

    R_world_cam: np.ndarray
    t_world_cam_m: np.ndarray
    world_frame: str = "world"
    camera_frame: str = "camera"

    def __post_init__(self):
        R = _matrix3x3(self.R_world_cam, "R_world_cam")
        t = _vector3(self.t_world_cam_m, "t_world_cam_m")
        for name in ("world_frame", "camera_frame"):
            v = getattr(self, name)
            if not isinstance(v, str) or not v.strip():
                raise OptivibError(f"{name}: expected a non-empty frame name, got {v!r}")
        object.__setattr__(self, "R_world_cam", _checked_rotation(R, "R_world_cam"))
        object.__setattr__(self, "t_world_cam_m", t)

    @property
    def T_world_cam(self) -> np.ndarray:
        """The 4x4 homogeneous transform camera -> world (translation in m)."""
        T = np.eye(4)
        T[:3, :3] = self.R_world_cam
        T[:3, 3] = self.t_world_cam_m
        return T

    def inverse_rt(self) -> tuple[np.ndarray, np.ndarray]:
        """``(R_cam_world, t_cam_world_m)``: the transform world -> camera."""
        R = self.R_world_cam.T
        return R, -R @ self.t_world_cam_m

    # -- file I/O ------------------------------------------------------------
    @classmethod
    def from_yaml(cls, path: str | os.PathLike) -> "Extrinsics":
        """Read ``frame.yaml`` (format in the module docstring).

        Raises
        ------
        OptivibError
            One line naming the file and the field: missing file, invalid
            YAML, unknown or missing keys, wrong shapes, non-numbers, a
            rotation matrix that is not orthonormal with det +1 within 1e-6
            (the deviation is reported), or a bad Euler sequence.
        """
        from ..io._yamlfile import parse_yaml

        path = Path(path)
        if not path.is_file():
            raise OptivibError(f"{path}: extrinsics file not found")
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise OptivibError(f"{path}: cannot read ({getattr(exc, 'strerror', None) or exc})") from None
        data = parse_yaml(text, str(path))
        if not isinstance(data, dict):
            raise OptivibError(f"{path}: expected a mapping with keys world_frame, t_world_cam_mm and "
                               f"one of {', '.join(_ROTATION_KEYS)}")
        unknown = [str(k) for k in data if k not in _KEYS]
        if unknown:
            raise OptivibError(f"{path}: unknown key {unknown[0]!r} (expected {', '.join(_KEYS)})")
        if "world_frame" not in data:
            raise OptivibError(f"{path}: field 'world_frame' missing (expected the name of the target frame)")
        world = data["world_frame"]
        if not isinstance(world, str) or not world.strip():
            raise OptivibError(f"{path}: field 'world_frame': expected a non-empty string, got {world!r}")
        camera = data.get("camera_frame", "camera")
        if not isinstance(camera, str) or not camera.strip():
            raise OptivibError(f"{path}: field 'camera_frame': expected a non-empty string, got {camera!r}")
        given = [k for k in _ROTATION_KEYS if k in data]
        if len(given) != 1:
            raise OptivibError(f"{path}: expected exactly one rotation field of {', '.join(_ROTATION_KEYS)}, "
                               f"got {len(given)}")
        key = given[0]
        try:
            R = _rotation_from_field(key, data[key])
        except OptivibError as exc:
            raise OptivibError(f"{path}: {exc}") from None
        if "t_world_cam_mm" not in data:
            raise OptivibError(f"{path}: field 't_world_cam_mm' missing (expected [x, y, z], the camera "
                               "origin in the world frame, mm)")
        try:
            t_mm = _vector3(data["t_world_cam_mm"], "t_world_cam_mm")
        except OptivibError as exc:
            raise OptivibError(f"{path}: {exc}") from None
        return cls(R, t_mm / 1000.0, world, camera)

    def to_yaml(self, path: str | os.PathLike) -> None:
        """Write ``frame.yaml`` atomically, with the rotation as ``R_world_cam`` (full precision)."""
        import yaml

        from ..io import atomic_write

        path = Path(path)
        if not path.parent.is_dir():
            raise OptivibError(f"{path}: output folder {path.parent} does not exist")
        body = {
            "world_frame": self.world_frame,
            "camera_frame": self.camera_frame,
            "R_world_cam": [[float(v) for v in row] for row in self.R_world_cam],
            "t_world_cam_mm": [float(v) * 1000.0 for v in self.t_world_cam_m],
        }
        header = ("# optivib frame.yaml: p_world = R_world_cam @ p_cam + t_world_cam\n"
                  "# R_world_cam: rotation camera -> world (rows); t_world_cam_mm: camera origin in world, mm\n")
        with atomic_write(path) as f:
            f.write(header)
            yaml.safe_dump(body, f, default_flow_style=None, sort_keys=False)


# ---------------------------------------------------------------------------
# field parsing


def _numbers(value, field: str, shape: tuple[int, ...], what: str) -> np.ndarray:
    if isinstance(value, (str, bytes, bool)) or value is None:
        raise OptivibError(f"field '{field}': expected {what}, got {value!r}")
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise OptivibError(f"field '{field}': expected {what}, got {value!r}") from None
    if a.shape != shape:
        raise OptivibError(f"field '{field}': expected {what}, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise OptivibError(f"field '{field}': expected finite numbers, got {value!r}")
    return a


def _matrix3x3(value, field: str) -> np.ndarray:
    return _numbers(value, field, (3, 3), "a 3x3 matrix (list of 3 rows of 3 numbers)")


def _vector3(value, field: str) -> np.ndarray:
    return _numbers(value, field, (3,), "3 numbers [x, y, z]")


def _checked_rotation(R: np.ndarray, field: str) -> np.ndarray:
    orth, det_dev = _rotation_deviation(R)
    if orth > ORTHONORMAL_TOL:
        raise OptivibError(f"field '{field}': not orthonormal (max |R^T R - I| = {orth:.3g} > {ORTHONORMAL_TOL:g}); "
                           "give more digits or use rotvec_world_cam_rad / euler_world_cam_deg")
    if det_dev > ORTHONORMAL_TOL:
        raise OptivibError(f"field '{field}': determinant is {np.linalg.det(R):.6g}, expected +1 "
                           "(a reflection, not a rotation: check the handedness of the axes)")
    return _nearest_rotation(R)


def _rotation_from_field(key: str, value) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    if key == "R_world_cam":
        return _checked_rotation(_matrix3x3(value, key), key)
    if key == "rotvec_world_cam_rad":
        return Rotation.from_rotvec(_vector3(value, key)).as_matrix()
    # euler_world_cam_deg: {seq: "xyz", angles: [...]}
    if not isinstance(value, dict) or set(value) != {"seq", "angles"}:
        raise OptivibError(f"field '{key}': expected a mapping {{seq: \"xyz\", angles: [a, b, c]}} (degrees)")
    seq = value["seq"]
    if not isinstance(seq, str) or len(seq) != 3:
        raise OptivibError(f"field '{key}.seq': expected 3 axis letters such as \"xyz\" or \"ZYX\", got {seq!r}")
    angles = _vector3(value["angles"], f"{key}.angles")
    try:
        return Rotation.from_euler(seq, angles, degrees=True).as_matrix()
    except ValueError:
        raise OptivibError(f"field '{key}.seq': {seq!r} is not a valid Euler sequence (letters x, y, z, "
                           "all lower case (extrinsic) or all upper case (intrinsic), no axis twice in a row)") \
            from None


# ---------------------------------------------------------------------------
# transforms


def _points_and_cov(p, cov, name_p: str, name_cov: str):
    p = np.asarray(p, dtype=float)
    if p.ndim < 1 or p.shape[-1] != 3:
        raise OptivibError(f"{name_p}: expected shape (n, 3), got {p.shape}")
    if cov is None:
        return p, None
    c = np.asarray(cov, dtype=float)
    if c.shape != p.shape + (3,):
        raise OptivibError(f"{name_cov}: expected shape {p.shape + (3,)} (one 3x3 covariance per point), "
                           f"got {c.shape}")
    return p, c


def _rotate_cov(R: np.ndarray, c: np.ndarray | None) -> np.ndarray | None:
    if c is None:
        return None
    return np.einsum("ij,...jk,lk->...il", R, c, R)


def to_world(p_cam_m, cov_cam_m2, extrinsics: Extrinsics):
    """Points from the camera frame to the world frame, with their covariance.

    ``p_world = R_world_cam @ p_cam + t_world_cam`` and
    ``Cov_world = R_world_cam @ Cov_cam @ R_world_cam^T`` (exact for a rigid
    transform; the uncertainty of the extrinsics itself is not included).

    Parameters
    ----------
    p_cam_m : (n, 3) array_like
        Points in the camera frame, m (any leading shape ``(..., 3)``).
    cov_cam_m2 : (n, 3, 3) array_like or None
        Their covariances, m².
    extrinsics : Extrinsics

    Returns
    -------
    p_world_m : (n, 3) ndarray
    cov_world_m2 : (n, 3, 3) ndarray or None
        None when ``cov_cam_m2`` is None.

    Examples
    --------
    >>> import numpy as np
    >>> ext = Extrinsics(np.array([[0., 0, 1], [-1, 0, 0], [0, -1, 0]]), np.array([1.0, 0, 0]), "boom")
    >>> p, _ = to_world([[0.0, 0.0, 2.0]], None, ext)   # 2 m along the optical axis
    >>> p.tolist()
    [[3.0, 0.0, 0.0]]
    """
    p, c = _points_and_cov(p_cam_m, cov_cam_m2, "p_cam_m", "cov_cam_m2")
    R, t = extrinsics.R_world_cam, extrinsics.t_world_cam_m
    return p @ R.T + t, _rotate_cov(R, c)


def to_camera(p_world_m, cov_world_m2, extrinsics: Extrinsics):
    """Points from the world frame to the camera frame (the inverse of :func:`to_world`).

    Parameters
    ----------
    p_world_m : (n, 3) array_like
        Points in the world frame, m.
    cov_world_m2 : (n, 3, 3) array_like or None
    extrinsics : Extrinsics

    Returns
    -------
    p_cam_m : (n, 3) ndarray
    cov_cam_m2 : (n, 3, 3) ndarray or None
    """
    p, c = _points_and_cov(p_world_m, cov_world_m2, "p_world_m", "cov_world_m2")
    R_cw, t_cw = extrinsics.inverse_rt()
    return p @ R_cw.T + t_cw, _rotate_cov(R_cw, c)


def displacement_to_world(d_cam, cov_cam, extrinsics: Extrinsics):
    """A displacement (free vector) from camera axes to world axes: rotation only, no translation.

    Use this, not :func:`to_world`, for :attr:`MarkerDisplacement.dxyz_cam_mm`.
    Unit-agnostic: the result has the unit of ``d_cam`` (and ``cov_cam`` its square).

    Parameters
    ----------
    d_cam : (n, 3) array_like
        Displacements in the camera axes.
    cov_cam : (n, 3, 3) array_like or None
    extrinsics : Extrinsics

    Returns
    -------
    d_world : (n, 3) ndarray
    cov_world : (n, 3, 3) ndarray or None

    Examples
    --------
    >>> import numpy as np
    >>> ext = Extrinsics(np.array([[0., 0, 1], [-1, 0, 0], [0, -1, 0]]), np.array([1.0, 0, 0]), "boom")
    >>> d, _ = displacement_to_world([[0.0, 0.0, 2.0]], None, ext)
    >>> d.tolist()
    [[2.0, 0.0, 0.0]]
    """
    d, c = _points_and_cov(d_cam, cov_cam, "d_cam", "cov_cam")
    R = extrinsics.R_world_cam
    return d @ R.T, _rotate_cov(R, c)


def image_displacement_to_world(dxy_mm, sigma_mm, extrinsics: Extrinsics):
    """A scaled image-plane displacement (scale or angular mode) in world axes.

    The displacement ``(dx, dy)`` (mm, image x right, y down, from
    :func:`scale_to_mm` or :func:`angular_to_mm`) is taken as the camera-frame
    vector ``(dx, dy, 0)`` and rotated by ``R_world_cam``.

    Assumes the motion lies in a plane parallel to the image plane (no motion
    along the optical axis, which a single camera without a pose cannot
    see); any such motion is silently missing from the result.  The
    covariance is ``R diag(sx², sy², 0) R^T``: rank 2, with zero variance
    along the optical axis by construction, not by measurement.

    Parameters
    ----------
    dxy_mm : (n, 2) array_like
        Image-plane displacement, mm.
    sigma_mm : (n,) or (n, 2) array_like or float
        Standard deviation, isotropic or per axis, mm.
    extrinsics : Extrinsics

    Returns
    -------
    dxyz_world_mm : (n, 3) ndarray
        Displacement in the world axes, mm.
    cov_world_mm2 : (n, 3, 3) ndarray
        Its covariance, mm² (``np.sqrt(np.diagonal(cov, axis1=1, axis2=2))``
        gives the per-axis sigma).

    Examples
    --------
    >>> import numpy as np
    >>> ext = Extrinsics(np.array([[0., 0, 1], [-1, 0, 0], [0, -1, 0]]), np.zeros(3), "boom")
    >>> d, c = image_displacement_to_world([[1.0, 2.0]], [0.1], ext)  # image down -> world -z
    >>> d.tolist(), np.round(np.sqrt(np.diagonal(c, axis1=1, axis2=2)), 6).tolist()
    ([[0.0, -1.0, -2.0]], [[0.0, 0.1, 0.1]])
    """
    d = np.asarray(dxy_mm, dtype=float)
    if d.ndim < 1 or d.shape[-1] != 2:
        raise OptivibError(f"dxy_mm: expected shape (n, 2) (image x, y in mm), got {d.shape}")
    s = np.asarray(sigma_mm, dtype=float)
    try:
        s2 = np.broadcast_to(s[..., None] if s.shape == d.shape[:-1] or s.ndim == 0 else s, d.shape)
    except ValueError:
        raise OptivibError(f"sigma_mm: expected shape {d.shape[:-1]} (isotropic) or {d.shape} (per axis), "
                           f"got {s.shape}") from None
    d3 = np.concatenate([d, np.zeros(d.shape[:-1] + (1,))], axis=-1)
    c3 = np.zeros(d.shape[:-1] + (3, 3))
    c3[..., 0, 0] = s2[..., 0] ** 2
    c3[..., 1, 1] = s2[..., 1] ** 2
    R = extrinsics.R_world_cam
    return d3 @ R.T, _rotate_cov(R, c3)
