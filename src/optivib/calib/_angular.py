"""Angular resolution of a telescope camera from known telescope rotations.

The procedure of Ehrhart & Lienhart [1]_, Section 4: an image-assisted total
station rotates its telescope by precisely known angles, horizontally (Hz)
and vertically (V, zenith angle), while its on-axis camera records a fixed
circular target.  Per telescope position the frames (and the angle readings
streamed alongside) are averaged; per rotation series the image coordinate of
the target is fitted against the reference angle by orthogonal regression,
because both are noisy.  The angular resolution is the inverse slope,
arc seconds per pixel.  A two-sided test at 99 % decides whether the
horizontal and the vertical resolution differ; if not, the pixels are
square and the two values are combined.

* :func:`calibrate_angular` -- table (CSV or columns) -> :class:`AngularCalibration`;
* :func:`york_fit` -- the straight-line fit with errors in both coordinates
  (York et al. 2004 [2]_), usable on its own.

References
----------
.. [1] Ehrhart, M., Lienhart, W. (2015). Image-based dynamic deformation
   monitoring of civil engineering structures from long ranges. Proc. SPIE
   9405, 94050J. https://doi.org/10.1117/12.2077929
.. [2] York, D., Evensen, N. M., Martinez, M. L., De Basabe Delgado, J.
   (2004). Unified equations for the slope, intercept, and standard errors
   of the best straight line. Am. J. Phys. 72(3), 367-375.
   https://doi.org/10.1119/1.1632486
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._errors import OptivibError
from ..io._csvfile import read_csv_rows

__all__ = ["ANGLE_UNITS", "AngularAxisFit", "AngularCalibration", "AngularTable", "LineFit", "ResolutionTest",
           "calibrate_angular", "read_angular_table", "resolution_test", "york_fit"]

#: radians per unit of the angle columns
ANGLE_UNITS: dict[str, float] = {"gon": math.pi / 200.0, "deg": math.pi / 180.0, "arcsec": math.pi / 648000.0}
ARCSEC_PER_RAD = 648000.0 / math.pi

#: fewest telescope positions per rotation series (a line and one degree of freedom)
MIN_POSITIONS = 3

#: series inference: two positions share an angle when their means differ by less than
#: max(_SAME_MIN_ARCSEC, _SAME_K * largest per-position standard error of the angles);
#: _SAME_UNKNOWN_ARCSEC when no position has two frames (no scatter known)
_SAME_MIN_ARCSEC = 2.0
_SAME_K = 6.0
_SAME_UNKNOWN_ARCSEC = 10.0

#: zenith correction refused when |sin V| is smaller (telescope within ~3 deg of the zenith)
_MIN_SIN_V = 0.05

_IMAGE_AXIS = {"hz": "x_px", "v": "y_px"}
_CROSS_AXIS = {"hz": "y_px", "v": "x_px"}
_ANGLE_NAME = {"hz": "Hz", "v": "V"}


# ---------------------------------------------------------------------------------------------
# the regression


@dataclass(frozen=True)
class LineFit:
    """Straight line ``y = intercept + slope * x`` fitted with errors in ``x`` and ``y``.

    Attributes
    ----------
    slope, intercept : float
        Best-fit line (units of y per unit of x, units of y).
    sigma_slope, sigma_intercept : float
        A-posteriori standard deviations: the a-priori ones times
        ``sqrt(reduced_chi2)`` (what ``scipy.odr`` calls ``sd_beta``).
    sigma_slope_apriori, sigma_intercept_apriori : float
        Standard deviations from the given sigmas alone (``sqrt(diag(cov_beta))``
        in ``scipy.odr``).
    cov_slope_intercept : float
        A-posteriori covariance of slope and intercept.
    chi2 : float
        Weighted sum of squared orthogonal residuals
        ``sum(W * (y - intercept - slope * x)**2)``.
    dof : int
        ``n - 2``.
    reduced_chi2 : float
        ``chi2 / dof`` (the a-posteriori variance factor).
    n_iter : int
        Iterations until the slope changed by less than the tolerance.
    x_adjusted, y_adjusted : ndarray
        The least-squares adjusted points, which lie on the line.
    """

    slope: float
    intercept: float
    sigma_slope: float
    sigma_intercept: float
    sigma_slope_apriori: float
    sigma_intercept_apriori: float
    cov_slope_intercept: float
    chi2: float
    dof: int
    reduced_chi2: float
    n_iter: int
    x_adjusted: np.ndarray
    y_adjusted: np.ndarray


def york_fit(x, y, sigma_x, sigma_y, *, rtol: float = 1e-14, max_iter: int = 200) -> LineFit:
    """Fit a straight line to points with errors in both coordinates (York et al. 2004).

    Minimises ``sum((dx_i / sigma_x_i)**2 + (dy_i / sigma_y_i)**2)`` over the
    line and the corrections ``(dx_i, dy_i)`` that move each point onto it --
    the weighted orthogonal regression (total least squares) of the paper
    [1]_, also called York or Deming regression.  Because every coordinate is
    divided by its own sigma, the result does not depend on the units of
    ``x`` and ``y`` (an unweighted orthogonal regression does).

    Parameters
    ----------
    x, y : (n,) array_like
        Coordinates, ``n >= 3``.
    sigma_x, sigma_y : (n,) array_like or float
        Standard deviations of ``x`` and ``y`` (errors uncorrelated); one of
        the two may be zero at a point, not both.
    rtol : float
        Convergence tolerance on the relative change of the slope.
    max_iter : int
        Iteration limit.

    Returns
    -------
    LineFit

    Raises
    ------
    OptivibError
        Fewer than 3 points, non-finite values, ``x`` without spread, both
        sigmas zero at a point, or no convergence.

    Notes
    -----
    York's iteration [2]_ (their eqns 13a-13e, with ``r_i = 0``)::

        W_i    = 1 / (sigma_y_i**2 + b**2 sigma_x_i**2)
        U_i    = x_i - sum(W x) / sum(W),  V_i = y_i - sum(W y) / sum(W)
        beta_i = W_i (U_i sigma_y_i**2 + b V_i sigma_x_i**2)
        b      = sum(W beta V) / sum(W beta U)

    starting from the ordinary least-squares slope; ``a = Ybar - b Xbar``.
    The a-priori standard deviations are York's
    ``sigma_b**2 = 1 / sum(W u**2)`` and ``sigma_a**2 = 1 / sum(W) + xbar**2 sigma_b**2``
    with ``u`` the adjusted ``x`` about their weighted mean.  The a-posteriori
    ones multiply them by ``sqrt(chi2 / (n - 2))``, which makes them honest
    when the given sigmas are right only up to a common factor (e.g. frames
    that are not independent); both are first-order (linearised) values.

    References
    ----------
    .. [1] Ehrhart, M., Lienhart, W. (2015), Proc. SPIE 9405, 94050J, Section 4.
    .. [2] York, D. et al. (2004), Am. J. Phys. 72(3), 367-375.

    Examples
    --------
    Points exactly on ``y = 1 + 2 x``:

    >>> f = york_fit([0.0, 1.0, 2.0, 3.0], [1.0, 3.0, 5.0, 7.0], 0.1, 0.2)
    >>> round(f.slope, 12), round(f.intercept, 12), f.dof
    (2.0, 1.0, 2)
    """
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    n = x.size
    if y.size != n:
        raise OptivibError(f"york_fit: x has {n} values, y {y.size}: expected the same number")
    if n < 3:
        raise OptivibError(f"york_fit: {n} points, expected at least 3")
    sx2 = np.broadcast_to(np.asarray(sigma_x, dtype=float), (n,)) ** 2
    sy2 = np.broadcast_to(np.asarray(sigma_y, dtype=float), (n,)) ** 2
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y)) and np.all(np.isfinite(sx2))
            and np.all(np.isfinite(sy2))):
        raise OptivibError("york_fit: non-finite coordinates or sigmas")
    if np.any(sx2 < 0) or np.any(sy2 < 0) or np.any(sx2 + sy2 == 0):
        raise OptivibError("york_fit: sigmas must be >= 0 and not both zero at a point")
    # centre for numerical conditioning; the line is shifted back at the end
    x0, y0 = float(x.mean()), float(y.mean())
    xc, yc = x - x0, y - y0
    sxx = float(xc @ xc)
    if not sxx > 0:
        raise OptivibError("york_fit: x has no spread")
    b = float(xc @ yc) / sxx
    scale = math.sqrt(max(float(yc @ yc), 1e-300) / sxx)  # typical |slope|, for a slope near 0
    n_iter = 0
    for n_iter in range(1, max_iter + 1):
        w = 1.0 / (sy2 + b * b * sx2)
        xbar = float(w @ xc) / float(w.sum())
        ybar = float(w @ yc) / float(w.sum())
        u, v = xc - xbar, yc - ybar
        beta = w * (u * sy2 + b * v * sx2)
        den = float((w * beta) @ u)
        if den == 0.0:
            raise OptivibError("york_fit: degenerate data (no slope can be fitted)")
        b_new = float((w * beta) @ v) / den
        done = abs(b_new - b) <= rtol * (abs(b_new) + 1e-3 * scale)
        b = b_new
        if done:
            break
    else:
        raise OptivibError(f"york_fit: no convergence in {max_iter} iterations")
    w = 1.0 / (sy2 + b * b * sx2)
    sw = float(w.sum())
    xbar = float(w @ xc) / sw
    ybar = float(w @ yc) / sw
    a_c = ybar - b * xbar
    u, v = xc - xbar, yc - ybar
    beta = w * (u * sy2 + b * v * sx2)
    x_adj = xbar + beta
    xbar_adj = float(w @ x_adj) / sw
    ua = x_adj - xbar_adj
    var_b = 1.0 / float(w @ (ua * ua))
    chi2 = float(w @ (yc - a_c - b * xc) ** 2)
    dof = n - 2
    red = chi2 / dof
    # intercept at x = 0 of the original coordinates: a = a_c + y0 - b x0
    a = a_c + y0 - b * x0
    xm = xbar_adj + x0  # weighted mean of the adjusted x, original coordinates
    var_a = 1.0 / sw + xm ** 2 * var_b
    cov_ab = -xm * var_b
    return LineFit(slope=b, intercept=a, sigma_slope=math.sqrt(var_b * red), sigma_intercept=math.sqrt(var_a * red),
                   sigma_slope_apriori=math.sqrt(var_b), sigma_intercept_apriori=math.sqrt(var_a),
                   cov_slope_intercept=cov_ab * red, chi2=chi2, dof=dof, reduced_chi2=red, n_iter=n_iter,
                   x_adjusted=x_adj + x0, y_adjusted=a + b * (x_adj + x0))


# ---------------------------------------------------------------------------------------------
# the table


@dataclass(frozen=True)
class AngularTable:
    """Valid rows of an angular-calibration table, angles in rad (see :func:`read_angular_table`)."""

    source: str
    position: np.ndarray  # str, one per valid row
    hz_rad: np.ndarray
    v_rad: np.ndarray
    x_px: np.ndarray
    y_px: np.ndarray
    series: np.ndarray | None  # "hz"/"v" per row, or None without a series column
    row: np.ndarray  # row number (header = row 1)
    angle_units: dict  # {"hz": unit, "v": unit}
    columns: dict  # {"hz": column name, "v": ..., ...}
    n_rows: int  # data rows read, valid or not
    n_invalid: int  # rows skipped because valid == 0


def _norm(name) -> str:
    return str(name).strip().lower()


def _angle_column(names: dict[str, str], base: str, angle_unit: str | None, src: str) -> tuple[str, str]:
    """(column name as written, unit) of the ``hz`` or ``v`` column."""
    found = [(orig, None) for key, orig in names.items() if key == base]
    found += [(orig, u) for key, orig in names.items() for u in ANGLE_UNITS if key == f"{base}_{u}"]
    if not found:
        alts = ", ".join(f"'{base}_{u}'" for u in ANGLE_UNITS)
        raise OptivibError(f"{src}: missing column '{base}' (or {alts}): expected the reference "
                           f"{_ANGLE_NAME[base]} angle of every row")
    if len(found) > 1:
        raise OptivibError(f"{src}: columns {', '.join(repr(f[0]) for f in found)} all give the "
                           f"{_ANGLE_NAME[base]} angle: expected one of them")
    col, unit = found[0]
    if unit is None:
        if angle_unit is None:
            angle_unit = "gon"
        if angle_unit not in ANGLE_UNITS:
            raise OptivibError(f"angle_unit {angle_unit!r}: expected one of {', '.join(ANGLE_UNITS)}")
        unit = angle_unit
    return col, unit


def _bad_value(raw) -> str:
    if raw is None or (isinstance(raw, str) and raw.strip() == ""):
        return "missing value"
    return f"got {str(raw).strip()!r}"


def _numeric(raw: list, rows: np.ndarray, col: str, src: str, what: str) -> np.ndarray:
    """Finite floats of one column, or an error naming the first bad row."""
    try:
        vals = np.asarray(raw, dtype=float)
        bad = ~np.isfinite(vals)
    except (TypeError, ValueError):
        vals = None
        bad = np.zeros(len(raw), bool)
        for i, r in enumerate(raw):
            try:
                bad[i] = not math.isfinite(float(r))
            except (TypeError, ValueError):
                bad[i] = True
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise OptivibError(f"{src}: row {int(rows[i])}, column '{col}': {_bad_value(raw[i])}, expected {what}")
    return vals


def read_angular_table(table_or_path, *, angle_unit: str | None = "gon") -> AngularTable:
    """Read and check an angular-calibration table.

    Parameters
    ----------
    table_or_path : path or mapping
        A CSV file with a header row, one row per video frame, or a mapping
        of column name -> sequence (a dict of arrays, a ``pandas.DataFrame``).
        Columns (names case-insensitive, any order, others ignored):

        ``position``
            id of the telescope position (any text);
        ``hz``, ``v``
            reference horizontal angle and zenith angle of the telescope, in
            ``angle_unit``; or ``hz_gon``, ``v_deg``, ``hz_arcsec``, ... with
            the unit in the name (then ``angle_unit`` is not used for it);
        ``x_px``, ``y_px``
            image coordinates of the fixed target;
        ``valid`` (optional)
            ``1``/``0`` (or ``true``/``false``): rows with 0 are skipped
            unread, whatever else they hold;
        ``series`` (optional)
            ``hz`` or ``v``: the rotation series of the row's position.
    angle_unit : {"gon", "deg", "arcsec"}
        Unit of bare ``hz`` / ``v`` columns.

    Returns
    -------
    AngularTable
        The valid rows, angles in rad.

    Raises
    ------
    OptivibError
        One line naming the file, the row and the column: a missing column,
        a missing, empty, non-numeric or non-finite value in a valid row, a
        ``valid`` or ``series`` value other than the ones above, no valid row.

    Notes
    -----
    Row numbers count the header as row 1, as a spreadsheet does (row 2 is
    the first data row; for a mapping, its first element).  Blank lines of a
    CSV file are skipped.
    """
    if isinstance(table_or_path, Mapping) or hasattr(table_or_path, "columns"):
        src = "<table>"
        keys = list(table_or_path.columns if hasattr(table_or_path, "columns") else table_or_path.keys())
        data = {k: list(np.asarray(table_or_path[k], dtype=object).ravel()) for k in keys}
        lengths = {len(v) for v in data.values()}
        if len(lengths) > 1:
            raise OptivibError(f"{src}: columns of different lengths {sorted(lengths)}: expected one length")
        n_rows = lengths.pop() if lengths else 0
        rows = np.arange(2, n_rows + 2)
        header = [str(k) for k in keys]
        cols_raw = [data[k] for k in keys]
    else:
        path = Path(os.fspath(table_or_path))
        src = str(path)
        header, numbered = read_csv_rows(path, ragged="pad")
        body = [r for _, r in numbered]
        line_nos = [n for n, _ in numbered]
        n_rows = len(body)
        rows = np.asarray(line_nos, dtype=int)
        cols_raw = [list(c) for c in zip(*body)] if body else [[] for _ in header]

    names: dict[str, str] = {}
    for h in header:
        key = _norm(h)
        if not key:  # an unnamed column (e.g. a trailing comma) is ignored
            continue
        if key in names:
            raise OptivibError(f"{src}: column '{h}' appears twice in the header")
        names[key] = str(h)
    raw = {_norm(h): c for h, c in zip(header, cols_raw)}

    hz_col, hz_unit = _angle_column(names, "hz", angle_unit, src)
    v_col, v_unit = _angle_column(names, "v", angle_unit, src)
    for req in ("position", "x_px", "y_px"):
        if req not in names:
            what = {"position": "the telescope-position id of every row",
                    "x_px": "the target's image x coordinate", "y_px": "the target's image y coordinate"}[req]
            raise OptivibError(f"{src}: missing column '{req}': expected {what}")

    keep = np.ones(n_rows, bool)
    if "valid" in names:
        col = names["valid"]
        for i, r in enumerate(raw["valid"]):
            s = _norm(r) if r is not None else ""
            if s in ("1", "1.0", "true"):
                continue
            if s in ("0", "0.0", "false"):
                keep[i] = False
                continue
            raise OptivibError(f"{src}: row {int(rows[i])}, column '{col}': {_bad_value(r)}, expected 0 or 1")
    n_invalid = int((~keep).sum())
    idx = np.flatnonzero(keep)
    if idx.size == 0:
        raise OptivibError(f"{src}: no valid data rows" + (f" ({n_invalid} with valid = 0)" if n_invalid else ""))
    rows_k = rows[idx]

    def take(key):
        c = raw[key]
        return [c[i] for i in idx]

    pos_raw = take("position")
    position = np.empty(idx.size, dtype=object)
    for i, p in enumerate(pos_raw):
        s = "" if p is None else str(p).strip()
        if s == "" or s.lower() == "nan":
            raise OptivibError(f"{src}: row {int(rows_k[i])}, column '{names['position']}': missing value, "
                               "expected a telescope-position id")
        position[i] = s
    hz = _numeric(take(_norm(hz_col)), rows_k, hz_col, src, f"a number (Hz angle in {hz_unit})")
    v = _numeric(take(_norm(v_col)), rows_k, v_col, src, f"a number (zenith angle V in {v_unit})")
    x = _numeric(take("x_px"), rows_k, names["x_px"], src, "a number (image x, px)")
    y = _numeric(take("y_px"), rows_k, names["y_px"], src, "a number (image y, px)")
    series = None
    if "series" in names:
        series = np.empty(idx.size, dtype=object)
        for i, s in enumerate(take("series")):
            t = _norm(s) if s is not None else ""
            if t not in ("hz", "v"):
                raise OptivibError(f"{src}: row {int(rows_k[i])}, column '{names['series']}': {_bad_value(s)}, "
                                   "expected 'hz' or 'v'")
            series[i] = t
    return AngularTable(source=src, position=position, hz_rad=hz * ANGLE_UNITS[hz_unit],
                        v_rad=v * ANGLE_UNITS[v_unit], x_px=x, y_px=y, series=series, row=rows_k,
                        angle_units={"hz": hz_unit, "v": v_unit},
                        columns={"position": names["position"], "hz": hz_col, "v": v_col, "x_px": names["x_px"],
                                 "y_px": names["y_px"], "valid": names.get("valid"), "series": names.get("series")},
                        n_rows=n_rows, n_invalid=n_invalid)


# ---------------------------------------------------------------------------------------------
# results


@dataclass(frozen=True)
class AngularAxisFit:
    """The fit of one rotation series (``axis`` ``"hz"`` or ``"v"``).

    Per-position arrays are in the order the positions first appear in the
    table.

    Attributes
    ----------
    axis : {"hz", "v"}
        Rotation series: horizontal (image coordinate ``x_px``) or vertical
        (``y_px``).
    image_axis : {"x_px", "y_px"}
        Image coordinate fitted.
    arcsec_per_px, sigma_arcsec_per_px : float
        Angular resolution ``|1 / slope|`` and its a-posteriori standard
        deviation (first order: ``sigma_slope / slope**2``).
    sign : {+1, -1}
        +1 if the image coordinate increases when the telescope angle (Hz or
        V as read, before the zenith correction) increases.
    slope_px_per_rad, sigma_slope_px_per_rad : float
        Fitted slope (image coordinate per abscissa angle) and its
        a-posteriori sigma.
    sigma_slope_apriori_px_per_rad : float
        Slope sigma from the per-position standard errors alone.
    intercept_px, sigma_intercept_px : float
        Image coordinate at the reference angle ``angle_ref_rad``.
    reduced_chi2 : float
        A-posteriori variance factor ``chi2 / dof``; about 1 when the
        standard errors of the position means describe their scatter about
        the line.
    dof : int
        ``n_positions - 2``.
    positions : tuple of str
        Position ids.
    n_frames : (n_positions,) ndarray of int
        Frames averaged per position.
    angle_rad : (n_positions,) ndarray
        Mean telescope angle of each position as read (Hz or V).
    offset_rad, sigma_offset_rad : (n_positions,) ndarray
        The abscissa of the fit: the angle relative to ``angle_ref_rad``,
        for the Hz series times ``sin(V)`` when ``zenith_corrected``, and
        its standard error.
    coord_px, sigma_coord_px : (n_positions,) ndarray
        Mean image coordinate and its standard error.
    residual_px : (n_positions,) ndarray
        ``coord_px - (intercept_px + slope * offset_rad)``.
    residual_arcsec : (n_positions,) ndarray
        The same misfit as an angle: ``residual_px * arcsec_per_px``.
    angle_ref_rad : float
        Mean of the positions' angles: the abscissa origin.
    zenith_angle_rad : float
        Mean zenith angle V of the series' positions.
    zenith_corrected : bool
        Whether ``offset_rad`` includes the factor ``sin(V)`` (Hz series only).
    weights : {"per_position", "pooled", "equal_px"}
        Where the standard errors come from (see :func:`calibrate_angular`).
    path_angle_rad, sigma_path_angle_rad : float
        Angle between the target's path in the image and ``image_axis``
        (``atan`` of the cross coordinate's slope over the fitted slope): a
        rolled camera or a misassigned series shows here.  Not corrected for.
    frame_offset_rad, frame_coord_px : ndarray
        Abscissa and image coordinate of every frame (for plots).
    frame_position : ndarray of int
        Index into ``positions`` of every frame.
    """

    axis: str
    image_axis: str
    arcsec_per_px: float
    sigma_arcsec_per_px: float
    sign: int
    slope_px_per_rad: float
    sigma_slope_px_per_rad: float
    sigma_slope_apriori_px_per_rad: float
    intercept_px: float
    sigma_intercept_px: float
    reduced_chi2: float
    dof: int
    positions: tuple
    n_frames: np.ndarray
    angle_rad: np.ndarray
    offset_rad: np.ndarray
    sigma_offset_rad: np.ndarray
    coord_px: np.ndarray
    sigma_coord_px: np.ndarray
    residual_px: np.ndarray
    residual_arcsec: np.ndarray
    angle_ref_rad: float
    zenith_angle_rad: float
    zenith_corrected: bool
    weights: str
    path_angle_rad: float
    sigma_path_angle_rad: float
    frame_offset_rad: np.ndarray
    frame_coord_px: np.ndarray
    frame_position: np.ndarray

    @property
    def n_positions(self) -> int:
        """Number of telescope positions in the series."""
        return len(self.positions)

    @property
    def n_frames_total(self) -> int:
        """Number of frames (valid rows) in the series."""
        return int(np.sum(self.n_frames))

    @property
    def residual_rms_px(self) -> float:
        """RMS of the per-position residuals, px."""
        return float(np.sqrt(np.mean(self.residual_px ** 2)))

    @property
    def residual_rms_arcsec(self) -> float:
        """RMS of the per-position residuals as an angle, arcsec."""
        return float(np.sqrt(np.mean(self.residual_arcsec ** 2)))

    @property
    def direction(self) -> str:
        """``"x_px increases with Hz"`` or ``"... decreases ..."``."""
        return f"{self.image_axis} {'increases' if self.sign > 0 else 'decreases'} with {_ANGLE_NAME[self.axis]}"


@dataclass(frozen=True)
class ResolutionTest:
    """Two-sided test of ``H0: arcsec_per_px_hz == arcsec_per_px_v``.

    Attributes
    ----------
    difference_arcsec_per_px : float
        ``arcsec_per_px_hz - arcsec_per_px_v``.
    sigma_difference_arcsec_per_px : float
        ``sqrt(sigma_hz**2 + sigma_v**2)`` (the two fits are independent).
    statistic : float
        ``difference / sigma_difference``.
    dof : float
        Welch-Satterthwaite degrees of freedom of the statistic's Student t
        distribution.
    p_value : float
        Two-sided: ``2 * t.sf(|statistic|, dof)``.
    critical_value : float
        ``t.ppf(1 - (1 - confidence) / 2, dof)``.
    confidence : float
        Confidence level of the test, e.g. 0.99.
    significant : bool
        ``|statistic| > critical_value`` (equivalently ``p_value < 1 - confidence``).
    distribution : str
        ``"student_t"``.
    """

    difference_arcsec_per_px: float
    sigma_difference_arcsec_per_px: float
    statistic: float
    dof: float
    p_value: float
    critical_value: float
    confidence: float
    significant: bool
    distribution: str = "student_t"


@dataclass(frozen=True)
class AngularCalibration:
    """Result of :func:`calibrate_angular`.

    Attributes
    ----------
    hz, v : AngularAxisFit
        The horizontal and the vertical rotation series.
    test : ResolutionTest
        Whether the two resolutions differ.
    arcsec_per_px, sigma_arcsec_per_px : float or None
        Combined resolution (inverse-variance weighted mean of the two) and
        its sigma when the test is not significant (square pixels), else
        None.  This is the value for ``optivib track --angular-resolution``.
    source : str
        File name, or ``"<table>"``.
    angle_units : dict
        Unit of the Hz and V columns read.
    confidence : float
    correct_zenith : bool
    series_source : {"column", "inferred"}
        Whether the ``series`` column or the inference rule assigned the positions.
    n_rows, n_invalid : int
        Data rows read, and rows skipped for ``valid = 0``.
    """

    hz: AngularAxisFit
    v: AngularAxisFit
    test: ResolutionTest
    arcsec_per_px: float | None
    sigma_arcsec_per_px: float | None
    source: str
    angle_units: dict
    confidence: float
    correct_zenith: bool
    series_source: str
    n_rows: int
    n_invalid: int

    @property
    def arcsec_per_px_hz(self) -> float:
        """Horizontal angular resolution, arcsec/px."""
        return self.hz.arcsec_per_px

    @property
    def sigma_arcsec_per_px_hz(self) -> float:
        """Its standard deviation, arcsec/px."""
        return self.hz.sigma_arcsec_per_px

    @property
    def arcsec_per_px_v(self) -> float:
        """Vertical angular resolution, arcsec/px."""
        return self.v.arcsec_per_px

    @property
    def sigma_arcsec_per_px_v(self) -> float:
        """Its standard deviation, arcsec/px."""
        return self.v.sigma_arcsec_per_px

    def to_dict(self) -> dict:
        """Plain (YAML/JSON-ready) nested dict, units in the key names (the ``angular.yaml`` schema)."""
        t = self.test

        def axis(f: AngularAxisFit) -> dict:
            ang = self.angle_units[f.axis]
            k = 1.0 / ANGLE_UNITS[ang]
            return {
                "image_axis": f.image_axis,
                "sign": int(f.sign),
                "direction": f.direction,
                "arcsec_per_px": f.arcsec_per_px,
                "sigma_arcsec_per_px": f.sigma_arcsec_per_px,
                "px_per_arcsec": f.slope_px_per_rad / ARCSEC_PER_RAD,
                "sigma_px_per_arcsec": f.sigma_slope_px_per_rad / ARCSEC_PER_RAD,
                "sigma_px_per_arcsec_apriori": f.sigma_slope_apriori_px_per_rad / ARCSEC_PER_RAD,
                "intercept_px": f.intercept_px,
                "sigma_intercept_px": f.sigma_intercept_px,
                "n_positions": f.n_positions,
                "n_frames": f.n_frames_total,
                "dof": f.dof,
                "reduced_chi2": f.reduced_chi2,
                "residual_rms_px": f.residual_rms_px,
                "residual_rms_arcsec": f.residual_rms_arcsec,
                "weights": f.weights,
                f"angle_ref_{ang}": f.angle_ref_rad * k,
                f"zenith_angle_{ang}": f.zenith_angle_rad * k,
                "zenith_corrected": f.zenith_corrected,
                "path_angle_deg": math.degrees(f.path_angle_rad),
                "sigma_path_angle_deg": math.degrees(f.sigma_path_angle_rad),
                "positions": [
                    {"position": p, "n_frames": int(nf), f"{f.axis}_{ang}": float(a * k),
                     "offset_arcsec": float(o * ARCSEC_PER_RAD), "sigma_offset_arcsec": float(so * ARCSEC_PER_RAD),
                     f"{f.image_axis}": float(c), f"sigma_{f.image_axis}": float(sc),
                     "residual_px": float(rp), "residual_arcsec": float(ra)}
                    for p, nf, a, o, so, c, sc, rp, ra in zip(f.positions, f.n_frames, f.angle_rad, f.offset_rad,
                                                              f.sigma_offset_rad, f.coord_px, f.sigma_coord_px,
                                                              f.residual_px, f.residual_arcsec)],
            }

        return {
            "arcsec_per_px": self.arcsec_per_px,
            "sigma_arcsec_per_px": self.sigma_arcsec_per_px,
            "arcsec_per_px_hz": self.arcsec_per_px_hz,
            "sigma_arcsec_per_px_hz": self.sigma_arcsec_per_px_hz,
            "arcsec_per_px_v": self.arcsec_per_px_v,
            "sigma_arcsec_per_px_v": self.sigma_arcsec_per_px_v,
            "square_pixels": not t.significant,
            "test": {
                "hypothesis": "arcsec_per_px_hz == arcsec_per_px_v (two-sided)",
                "difference_arcsec_per_px": t.difference_arcsec_per_px,
                "sigma_difference_arcsec_per_px": t.sigma_difference_arcsec_per_px,
                "statistic": t.statistic,
                "distribution": t.distribution,
                "dof": t.dof,
                "p_value": t.p_value,
                "critical_value": t.critical_value,
                "confidence": t.confidence,
                "significant": bool(t.significant),
            },
            "hz": axis(self.hz),
            "v": axis(self.v),
        }


# ---------------------------------------------------------------------------------------------
# the calibration


def _wrap(a):
    """Angle difference wrapped into [-pi, pi)."""
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi


def _position_stats(idx: np.ndarray, n: np.ndarray, q: np.ndarray):
    """Per-position mean and sample standard deviation (NaN for one frame)."""
    mean = np.bincount(idx, weights=q, minlength=n.size) / n
    d = q - mean[idx]
    ss = np.bincount(idx, weights=d * d, minlength=n.size)
    with np.errstate(invalid="ignore", divide="ignore"):
        sd = np.where(n > 1, np.sqrt(ss / np.maximum(n - 1, 1)), np.nan)
    return mean, sd


def _standard_errors(sd: np.ndarray, n: np.ndarray) -> tuple[np.ndarray | None, bool]:
    """Standard errors of the position means of one quantity in one series.

    ``sd / sqrt(n)`` where the position has >= 2 frames and scatter; else the
    pooled within-position sd of the series over sqrt(n).  None when no
    position has two frames.  Second value: whether pooling was needed.
    """
    ok = (n > 1) & np.isfinite(sd)
    dof = float(np.sum((n - 1)[ok]))
    if dof == 0:
        return None, False
    pooled = math.sqrt(float(np.sum(((n - 1) * np.where(ok, sd, 0.0) ** 2)[ok])) / dof)
    use = ok & (sd > 0)
    se = np.where(use, np.where(use, sd, 0.0) / np.sqrt(n), pooled / np.sqrt(n))
    return se, bool(np.any(~use))


def _cluster(values: np.ndarray, tol: float) -> list[np.ndarray]:
    """Groups of indices whose sorted values are chained by gaps < tol (single linkage)."""
    order = np.argsort(values, kind="stable")
    groups, cur = [], [order[0]]
    for a, b in zip(order[:-1], order[1:]):
        if values[b] - values[a] < tol:
            cur.append(b)
        else:
            groups.append(np.array(cur))
            cur = [b]
    groups.append(np.array(cur))
    return groups


def _infer_series(ids, hz_m, v_m, se_ang, first_row, src) -> tuple[np.ndarray, np.ndarray]:
    """Membership masks (hz, v) of the positions from their mean angles (see calibrate_angular)."""
    if se_ang is None:
        tol = _SAME_UNKNOWN_ARCSEC / ARCSEC_PER_RAD
    else:
        tol = max(_SAME_MIN_ARCSEC / ARCSEC_PER_RAD, _SAME_K * float(np.nanmax(se_ang)))
    hint = "; add a 'series' column (hz or v) to the table"
    out = []
    for axis, const in (("hz", v_m), ("v", hz_m)):
        groups = _cluster(const, tol)
        sizes = sorted((len(g) for g in groups), reverse=True)
        if len(sizes) > 1 and sizes[0] == sizes[1] and sizes[0] >= MIN_POSITIONS:
            other = "V" if axis == "hz" else "Hz"
            raise OptivibError(f"{src}: cannot infer the {_ANGLE_NAME[axis]} series: two groups of {sizes[0]} "
                               f"positions each share a {other} angle{hint}")
        g = max(groups, key=len)
        mask = np.zeros(ids.size, bool)
        mask[g] = True
        span = float(np.ptp(const[mask])) if mask.sum() > 1 else 0.0
        if span > 2 * tol:  # chained: the "constant" angle drifts through the group
            raise OptivibError(f"{src}: cannot infer the {_ANGLE_NAME[axis]} series: its positions' "
                               f"{'V' if axis == 'hz' else 'Hz'} angles drift over {span * ARCSEC_PER_RAD:.3g} "
                               f"arcsec (steps smaller than {tol * ARCSEC_PER_RAD:.3g} arcsec?){hint}")
        out.append(mask)
    hz_mask, v_mask = out
    lost = ~(hz_mask | v_mask)
    if lost.any():
        i = int(np.flatnonzero(lost)[0])
        raise OptivibError(f"{src}: row {first_row[i]}: position '{ids[i]}' differs from the horizontal series "
                           f"in V and from the vertical series in Hz: cannot tell its series{hint}")
    return hz_mask, v_mask


def _fit_series(axis: str, sel: np.ndarray, ids, n, first_row, stats, frames, correct_zenith: bool,
                src: str) -> AngularAxisFit:
    """Fit one rotation series; ``sel`` is the boolean mask of its positions."""
    (hz_m, hz_sd), (v_m, v_sd), (x_m, x_sd), (y_m, y_sd) = stats
    f_idx, f_hz, f_v, f_x, f_y = frames
    name = _ANGLE_NAME[axis]
    k = int(sel.sum())
    if k < MIN_POSITIONS:
        listed = ", ".join(str(p) for p in ids[sel]) or "none"
        raise OptivibError(f"{src}: the {name} series has {k} telescope position(s) ({listed}): expected at "
                           f"least {MIN_POSITIONS} to fit a line")
    n_s = n[sel]
    ang_m = (hz_m if axis == "hz" else v_m)[sel]
    v_pos = v_m[sel]
    ref = float(np.mean(ang_m))
    d_ang = ang_m - ref
    if float(np.ptp(d_ang)) == 0.0:
        raise OptivibError(f"{src}: the {name} series: its positions all have the same {name} angle, "
                           f"expected rotations about the {'vertical' if axis == 'hz' else 'horizontal'} axis")
    zen = bool(correct_zenith and axis == "hz")
    if zen:
        s = np.sin(v_pos)
        if np.any(np.abs(s) < _MIN_SIN_V):
            i = int(np.flatnonzero(np.abs(s) < _MIN_SIN_V)[0])
            raise OptivibError(f"{src}: row {first_row[np.flatnonzero(sel)[i]]}: zenith angle V = "
                               f"{math.degrees(v_pos[i]):.4g} deg is within 3 deg of the zenith or nadir: "
                               "the zenith correction dHz*sin(V) is undefined there (use --no-zenith-correction "
                               "only if the image really moves by dHz)")
        off = d_ang * s
    else:
        off = d_ang
    coord_m = (x_m if axis == "hz" else y_m)[sel]
    cross_m = (y_m if axis == "hz" else x_m)[sel]

    se_a, pa = _standard_errors((hz_sd if axis == "hz" else v_sd)[sel], n_s)
    se_c, pc = _standard_errors((x_sd if axis == "hz" else y_sd)[sel], n_s)
    se_x, px_ = _standard_errors((y_sd if axis == "hz" else x_sd)[sel], n_s)
    if zen and se_a is not None:
        se_v, _ = _standard_errors(v_sd[sel], n_s)
        se_v = np.zeros_like(se_a) if se_v is None else se_v
        se_off = np.sqrt((np.sin(v_pos) * se_a) ** 2 + (d_ang * np.cos(v_pos) * se_v) ** 2)
    else:
        se_off = se_a

    def fit(yv, sy):
        if sy is None or se_off is None or np.any(se_off ** 2 + sy ** 2 == 0):
            # no scatter known: equal errors in image pixels (angle error = 1 px over the
            # reduced-major-axis slope); the a-posteriori factor supplies the scale
            oc, yc = off - off.mean(), yv - yv.mean()
            sxy = float(oc @ yc)
            if sxy == 0.0:
                raise OptivibError(f"{src}: the {name} series: {_IMAGE_AXIS[axis]} does not change with {name}")
            b_rma = math.copysign(math.sqrt(float(yc @ yc) / float(oc @ oc)), sxy)
            return york_fit(off, yv, 1.0 / abs(b_rma), 1.0), "equal_px"
        return york_fit(off, yv, se_off, sy), None

    try:
        line, w_src = fit(coord_m, se_c)
    except OptivibError as exc:
        if str(exc).startswith("york_fit"):
            raise OptivibError(f"{src}: the {name} series: {str(exc)[len('york_fit: '):]}") from None
        raise
    weights = w_src or ("pooled" if (pa or pc) else "per_position")
    b = line.slope
    if not abs(b) > 5.0 * line.sigma_slope:
        raise OptivibError(f"{src}: the {name} series: {_IMAGE_AXIS[axis]} does not follow {name} (slope "
                           f"{b / ARCSEC_PER_RAD:.3g} +/- {line.sigma_slope / ARCSEC_PER_RAD:.2g} px/arcsec); "
                           "is the series assignment right?")
    alpha = ARCSEC_PER_RAD / abs(b)
    sigma_alpha = ARCSEC_PER_RAD * line.sigma_slope / b ** 2
    res_px = coord_m - (line.intercept + b * off)
    sign = int(np.sign(b * (np.mean(np.sin(v_pos)) if zen else 1.0)))
    # cross coordinate: path of the target in the image (diagnostic only)
    try:
        cl, _ = fit(cross_m, se_x if se_x is not None else None)
        bc, sbc = cl.slope, cl.sigma_slope
    except OptivibError:
        bc, sbc = 0.0, float("nan")
    path = math.atan(bc / b)
    r2 = b * b + bc * bc
    sigma_path = math.sqrt((b * sbc) ** 2 + (bc * line.sigma_slope) ** 2) / r2

    # frames of the series, in the fit's abscissa
    pos_index = np.full(ids.size, -1)
    pos_index[np.flatnonzero(sel)] = np.arange(k)
    fm = pos_index[f_idx] >= 0
    f_ang = (f_hz if axis == "hz" else f_v)[fm] - ref
    f_off = f_ang * np.sin(f_v[fm]) if zen else f_ang
    f_coord = (f_x if axis == "hz" else f_y)[fm]
    nan = np.full(k, np.nan)
    return AngularAxisFit(
        axis=axis, image_axis=_IMAGE_AXIS[axis], arcsec_per_px=alpha, sigma_arcsec_per_px=sigma_alpha, sign=sign,
        slope_px_per_rad=b, sigma_slope_px_per_rad=line.sigma_slope,
        sigma_slope_apriori_px_per_rad=line.sigma_slope_apriori if weights != "equal_px" else float("nan"),
        intercept_px=line.intercept, sigma_intercept_px=line.sigma_intercept, reduced_chi2=line.reduced_chi2,
        dof=line.dof, positions=tuple(str(p) for p in ids[sel]), n_frames=n_s.astype(int),
        angle_rad=ang_m, offset_rad=off,
        sigma_offset_rad=se_off if weights != "equal_px" else nan,
        coord_px=coord_m, sigma_coord_px=se_c if weights != "equal_px" else nan,
        residual_px=res_px, residual_arcsec=res_px * alpha, angle_ref_rad=ref,
        zenith_angle_rad=float(np.mean(v_pos)), zenith_corrected=zen, weights=weights,
        path_angle_rad=path, sigma_path_angle_rad=sigma_path,
        frame_offset_rad=f_off, frame_coord_px=f_coord, frame_position=pos_index[f_idx][fm])


def resolution_test(hz: AngularAxisFit, v: AngularAxisFit, confidence: float = 0.99) -> ResolutionTest:
    """Two-sided Welch t test of ``arcsec_per_px_hz == arcsec_per_px_v`` (see :func:`calibrate_angular`)."""
    from scipy import stats

    d = hz.arcsec_per_px - v.arcsec_per_px
    s1, s2 = hz.sigma_arcsec_per_px, v.sigma_arcsec_per_px
    sd = math.hypot(s1, s2)
    if sd == 0.0:  # both fits exact (noise-free data): no test possible beyond equality
        t = 0.0 if d == 0.0 else math.copysign(math.inf, d)
        dof = float(hz.dof + v.dof)
    else:
        t = d / sd
        dof = (s1 ** 2 + s2 ** 2) ** 2 / (s1 ** 4 / hz.dof + s2 ** 4 / v.dof)
    p = float(2.0 * stats.t.sf(abs(t), dof))
    crit = float(stats.t.ppf(1.0 - 0.5 * (1.0 - confidence), dof))
    return ResolutionTest(difference_arcsec_per_px=d, sigma_difference_arcsec_per_px=sd, statistic=t, dof=dof,
                          p_value=p, critical_value=crit, confidence=confidence, significant=bool(abs(t) > crit))


def calibrate_angular(table_or_path, *, angle_unit: str = "gon", confidence: float = 0.99,
                      correct_zenith: bool = True) -> AngularCalibration:
    """Angular resolution of a telescope camera from known telescope rotations.

    The calibration of Ehrhart & Lienhart [1]_, Section 4, on a table with one
    row per video frame (:func:`read_angular_table`): the telescope is
    rotated to known positions about the vertical axis (Hz series) and the
    horizontal axis (V series) while the camera sees a fixed target.

    Parameters
    ----------
    table_or_path : path or mapping
        CSV file or columns, see :func:`read_angular_table`.
    angle_unit : {"gon", "deg", "arcsec"}
        Unit of bare ``hz`` / ``v`` columns (``hz_deg`` etc. carry their own).
    confidence : float
        Confidence level of the test whether the horizontal and vertical
        resolutions differ, 0 < confidence < 1.
    correct_zenith : bool
        Scale horizontal rotations by ``sin(V)`` (see Notes).

    Returns
    -------
    AngularCalibration
        ``arcsec_per_px_hz``, ``arcsec_per_px_v`` with sigmas, the test, the
        combined ``arcsec_per_px`` (None when the difference is significant),
        and the per-series fits with per-position residuals.

    Raises
    ------
    OptivibError
        Bad table (see :func:`read_angular_table`), a series with fewer than
        3 positions, positions whose series cannot be inferred, an image
        coordinate that does not follow the angle, a bad ``confidence``.

    Notes
    -----
    **Series.**  With a ``series`` column every position belongs to the
    series named there (all its rows must agree).  Without one, the series
    are inferred from the positions' mean angles: positions share an angle
    when their means differ by less than ``max(2", 6 * the largest standard
    error of a position's mean angle)`` (10" when no position has two
    frames), chained.  The horizontal series is the largest group of
    positions sharing one V (they differ only in Hz), the vertical series the
    largest group sharing one Hz; a position at the crossing (same Hz and V
    as both) belongs to both.  A position in neither, two equally large
    groups, or a group whose shared angle drifts by more than twice the
    tolerance is an error: add a ``series`` column.

    **Averaging.**  Per position the mean Hz, V, x and y of its frames and
    their standard errors ``sd / sqrt(n_frames)`` (sample sd of the frames).
    Hz is unwrapped around the first row's value, so a series across 0 gon
    works.  A position with a single frame (or no scatter, e.g. quantised
    angles) takes the pooled within-position sd of its series over
    ``sqrt(n_frames)``; when no position of a series has two frames, nothing
    is known about the noise: the fit then gives both coordinates equal
    errors in image pixels (the angle's error is 1 px over the reduced-major-
    axis slope, ``weights = "equal_px"``) and the a-posteriori factor sets the
    scale.  Angle readings and image coordinates come from different sensors
    and are taken as uncorrelated.

    **Zenith correction.**  Rotating the telescope by ``dHz`` about the
    vertical axis turns the line of sight by ``dHz * sin(V)`` (V = zenith
    angle), so the target moves by that angle in the image.  By default the
    Hz series is fitted against ``(Hz - Hz_ref) * sin(V)`` per position (with
    the propagated standard error); in the paper's laboratory setup V is
    close to 100 gon, where ``sin(V) = 1`` and the correction vanishes.  At
    V = 70 gon it is 11 %.  The V series needs none.

    **Fit.**  Per series the mean image coordinate (``x_px`` for Hz,
    ``y_px`` for V) is fitted against the mean angle offset by the weighted
    orthogonal regression of :func:`york_fit` with the standard errors of
    both.  The slope sigma is a-posteriori (scaled by
    ``sqrt(chi2 / (n_positions - 2))``, so frames that are not independent
    or telescope pointing errors show in it).  ``arcsec_per_px = |1 / slope|``,
    its sigma ``sigma_slope / slope**2``; the sign of the slope gives the
    direction of the image axis.  Lens distortion is neglected (a line is
    fitted), as in the paper.

    **Test.**  ``T = (a_hz - a_v) / sqrt(s_hz**2 + s_v**2)``.  The sigmas are
    a-posteriori, estimated with ``n - 2`` degrees of freedom each, so ``T``
    follows Student's t with the Welch-Satterthwaite degrees of freedom
    ``(s_hz**2 + s_v**2)**2 / (s_hz**4 / dof_hz + s_v**4 / dof_v)`` (nearly
    normal for 20 positions a series).  Two-sided p-value; significant when
    ``|T|`` exceeds the ``1 - (1 - confidence) / 2`` quantile.  When not
    significant the pixels are square and the combined resolution is the
    inverse-variance weighted mean with sigma ``(1/s_hz**2 + 1/s_v**2)**-0.5``.
    (The paper's 1.9627 and 1.9632 "/px, +-0.0001 and +-0.0002, give 1.9628
    this way; the paper's 1.9630 is their plain mean.)

    References
    ----------
    .. [1] Ehrhart, M., Lienhart, W. (2015). Image-based dynamic deformation
       monitoring of civil engineering structures from long ranges. Proc.
       SPIE 9405, 94050J. https://doi.org/10.1117/12.2077929

    Examples
    --------
    Four positions per series, one frame each, 2 "/px and a few 0.01 px of noise:

    >>> d = [-90.0, -30.0, 30.0, 90.0]                           # arcsec
    >>> e = [0.01, -0.02, 0.02, -0.01]                           # px
    >>> table = {"position": ["h1", "h2", "h3", "h4", "v1", "v2", "v3", "v4"],
    ...          "hz_arcsec": [360000 + a for a in d] + [360000.0] * 4,
    ...          "v_arcsec": [324000.0] * 4 + [324000 + a for a in d],
    ...          "x_px": [100 - a / 2 + u for a, u in zip(d, e)] + [100.0] * 4,
    ...          "y_px": [80.0] * 4 + [80 + a / 2 - u for a, u in zip(d, e)]}
    >>> cal = calibrate_angular(table)
    >>> round(cal.arcsec_per_px_hz, 3), cal.hz.sign, round(cal.arcsec_per_px_v, 3), cal.v.sign
    (2.0, -1, 2.0, 1)
    >>> cal.test.significant, round(cal.arcsec_per_px, 3), cal.hz.weights
    (False, 2.0, 'equal_px')
    """
    if not (isinstance(confidence, (int, float)) and 0.0 < float(confidence) < 1.0):
        raise OptivibError(f"confidence {confidence!r}: expected a probability between 0 and 1, e.g. 0.99")
    if angle_unit not in ANGLE_UNITS:
        raise OptivibError(f"angle_unit {angle_unit!r}: expected one of {', '.join(ANGLE_UNITS)}")
    tab = read_angular_table(table_or_path, angle_unit=angle_unit)
    src = tab.source

    # positions in order of first appearance
    uniq, first, inv = np.unique(tab.position.astype(str), return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    idx = rank[inv.ravel()]
    ids = uniq[order].astype(object)
    first_row = tab.row[first[order]]
    n = np.bincount(idx, minlength=ids.size).astype(float)

    hz = tab.hz_rad[0] + _wrap(tab.hz_rad - tab.hz_rad[0])  # unwrapped around the first row
    hz0, v0, x0, y0 = float(hz[0]), float(tab.v_rad[0]), float(tab.x_px[0]), float(tab.y_px[0])
    st_hz = _position_stats(idx, n, hz - hz0)
    st_v = _position_stats(idx, n, tab.v_rad - v0)
    st_x = _position_stats(idx, n, tab.x_px - x0)
    st_y = _position_stats(idx, n, tab.y_px - y0)
    stats = ((st_hz[0] + hz0, st_hz[1]), (st_v[0] + v0, st_v[1]), (st_x[0] + x0, st_x[1]), (st_y[0] + y0, st_y[1]))
    frames = (idx, hz, tab.v_rad, tab.x_px, tab.y_px)

    if tab.series is not None:
        ser = np.empty(ids.size, dtype=object)
        for i in range(idx.size):
            p = idx[i]
            if ser[p] is None:
                ser[p] = tab.series[i]
            elif ser[p] != tab.series[i]:
                raise OptivibError(f"{src}: row {int(tab.row[i])}, column '{tab.columns['series']}': "
                                   f"'{tab.series[i]}' but position '{ids[p]}' is in series '{ser[p]}' in row "
                                   f"{first_row[p]}: expected one series per position")
        hz_mask, v_mask = ser == "hz", ser == "v"
        series_source = "column"
    else:
        se_hz, _ = _standard_errors(st_hz[1], n)
        se_v, _ = _standard_errors(st_v[1], n)
        se_ang = None if se_hz is None or se_v is None else np.maximum(se_hz, se_v)
        hz_mask, v_mask = _infer_series(ids, stats[0][0], stats[1][0], se_ang, first_row, src)
        series_source = "inferred"

    fit_hz = _fit_series("hz", hz_mask, ids, n, first_row, stats, frames, correct_zenith, src)
    fit_v = _fit_series("v", v_mask, ids, n, first_row, stats, frames, correct_zenith, src)
    test = resolution_test(fit_hz, fit_v, float(confidence))
    combined = sigma_c = None
    if not test.significant:
        s1, s2 = fit_hz.sigma_arcsec_per_px, fit_v.sigma_arcsec_per_px
        if s1 > 0 and s2 > 0:
            w1, w2 = s1 ** -2, s2 ** -2
            combined = (w1 * fit_hz.arcsec_per_px + w2 * fit_v.arcsec_per_px) / (w1 + w2)
            sigma_c = (w1 + w2) ** -0.5
        else:  # an exact fit (noise-free data) dominates
            exact = [f.arcsec_per_px for f in (fit_hz, fit_v) if f.sigma_arcsec_per_px == 0]
            combined, sigma_c = float(np.mean(exact)), 0.0
    return AngularCalibration(hz=fit_hz, v=fit_v, test=test, arcsec_per_px=combined, sigma_arcsec_per_px=sigma_c,
                              source=src, angle_units=dict(tab.angle_units), confidence=float(confidence),
                              correct_zenith=bool(correct_zenith), series_source=series_source,
                              n_rows=tab.n_rows, n_invalid=tab.n_invalid)
