"""Pose errors against a reference per DOF: mean and maximum absolute error (the paper's Tables IV-V)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .._errors import OptivibError
from ._trajectory import Trajectory

__all__ = ["ErrorTable", "errors_markdown", "pose_errors", "ERROR_COLUMNS"]

#: DOF labels and units of an :class:`ErrorTable`
ERROR_COLUMNS = ("x_mm", "y_mm", "z_mm", "gamma_x_deg", "gamma_y_deg", "gamma_z_deg")


def _ro(a):
    a = np.array(a, float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class ErrorTable:
    """Errors of one trajectory against a reference, per DOF in :data:`ERROR_COLUMNS` order.

    Attributes
    ----------
    name : str
        Name of the trajectory.
    reference : str
        Name of the reference.
    n : int
        Samples compared.
    mean_abs, max_abs, rms, mean : (6,) ndarray
        Mean absolute, maximum absolute, RMS and mean (signed) error; mm for
        x, y, z and degrees for gamma_x, gamma_y, gamma_z.
    t_span_s : (t0, t1)
        First and last compared time.
    """

    name: str
    reference: str
    n: int
    mean_abs: np.ndarray
    max_abs: np.ndarray
    rms: np.ndarray
    mean: np.ndarray
    t_span_s: tuple = (np.nan, np.nan)

    def __post_init__(self):
        for f in ("mean_abs", "max_abs", "rms", "mean"):
            object.__setattr__(self, f, _ro(np.asarray(getattr(self, f), float).reshape(6)))

    def to_markdown(self) -> str:
        """Rows: DOF; columns: mean |e|, max |e|, RMS, mean e."""
        lines = [f"Errors of {self.name} against {self.reference} ({self.n} samples, "
                 f"{self.t_span_s[0]:.6g} to {self.t_span_s[1]:.6g} s)", "",
                 "| DOF | mean abs | max abs | RMS | mean |", "|---|---|---|---|---|"]
        for k, c in enumerate(ERROR_COLUMNS):
            lines.append(f"| {c} | {self.mean_abs[k]:.4f} | {self.max_abs[k]:.4f} | {self.rms[k]:.4f} | "
                         f"{self.mean[k]:.4f} |")
        return "\n".join(lines) + "\n"

    def to_dict(self) -> dict:
        return {"name": self.name, "reference": self.reference, "n": int(self.n),
                "t_span_s": [float(x) for x in self.t_span_s],
                **{stat: dict(zip(ERROR_COLUMNS, map(float, getattr(self, stat))))
                   for stat in ("mean_abs", "max_abs", "rms", "mean")}}


def pose_errors(traj: Trajectory, reference: Trajectory, *, window=None) -> ErrorTable:
    """Mean and maximum absolute error per DOF of ``traj`` against ``reference``.

    Compared at ``traj``'s valid times inside the reference's span (the
    reference is interpolated there, linearly and by slerp).  Position errors
    ``p - p_ref`` in mm.  Orientation errors are the components, in degrees,
    of the rotation-vector error ``gamma = log(R R_ref^T)`` -- the small
    rotation about the reference frame's x, y and z axes that carries the
    reference orientation onto the estimate (the body-frame error
    ``log(R_ref^T R)`` expressed in the reference frame); not differences of
    Euler angles, so there is no wrap-around at +-180 deg.

    Parameters
    ----------
    traj, reference : Trajectory
        In the same frame.
    window : (t0, t1), optional
        Compare only there, s.

    Raises
    ------
    OptivibError
        No valid sample of ``traj`` overlaps the reference in time.
    """
    from ._fusion import pose_error_samples

    t, err = pose_error_samples(traj, reference, window=window)
    if t.size == 0:
        raise OptivibError(f"{traj.name or 'trajectory'}: no valid sample overlaps the reference "
                           f"{reference.name or ''} in time".replace("  ", " ").rstrip())
    e = err.copy()
    e[:, :3] *= 1e3
    e[:, 3:] = np.degrees(e[:, 3:])
    a = np.abs(e)
    return ErrorTable(name=traj.name, reference=reference.name, n=int(t.size), mean_abs=a.mean(axis=0),
                      max_abs=a.max(axis=0), rms=np.sqrt(np.mean(e ** 2, axis=0)), mean=e.mean(axis=0),
                      t_span_s=(float(t[0]), float(t[-1])))


def errors_markdown(tables: Sequence[ErrorTable], heading_level: int = 2) -> str:
    """Side-by-side tables like the paper's: mean absolute errors (Table IV), maximum absolute
    errors (Table V) and RMS errors, one column per trajectory, under headings of ``heading_level``
    (3 inside a document's level-2 section)."""
    if not tables:
        return ""
    head = "| DOF | " + " | ".join(t.name for t in tables) + " |"
    sep = "|---" * (len(tables) + 1) + "|"
    out = []
    for title, stat in (("Mean absolute errors", "mean_abs"), ("Maximum absolute errors", "max_abs"),
                        ("RMS errors", "rms")):
        out += [f"{'#' * int(heading_level)} {title} (against {tables[0].reference})", "", head, sep]
        for k, c in enumerate(ERROR_COLUMNS):
            out.append(f"| {c} | " + " | ".join(f"{getattr(t, stat)[k]:.4f}" for t in tables) + " |")
        out.append("")
    out += ["Samples compared: " + ", ".join(f"{t.name} {t.n}" for t in tables), ""]
    return "\n".join(out)
