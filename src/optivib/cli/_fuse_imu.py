"""``optivib fuse-imu``: fuse one vision displacement column with one accelerometer axis (Kalman filter +
Rauch-Tung-Striebel smoother); a thin wrapper over :func:`optivib.fusion.fuse_imu_vision` and
:func:`optivib.sensors.read_sensor_table`."""

from __future__ import annotations

import contextlib
import csv
import json
import logging
import math
from pathlib import Path

import click
import numpy as np

from .._errors import OptivibError
from .options import check_output_file, make_output_file_folder

logger = logging.getLogger(__name__)

#: columns of the output CSV
COLUMNS = ("t_s", "disp_mm", "sigma_mm", "vel_m_s", "bias_m_s2", "sigma_vel_m_s", "sigma_bias_m_s2", "valid")
#: length unit of a vision column, from its suffix -> factor to m
_LENGTH_UNITS = {"_mm": 1e-3, "_m": 1.0}
_TRUE = {"1", "true", "yes", "1.0"}
_FALSE = {"0", "false", "no", "0.0"}


def _finite(ctx, param, value):
    if value is not None and not math.isfinite(value):
        raise OptivibError(f"{param.opts[0]} {value:g}: expected a finite time in s")
    return value


def _positive(unit):
    def check(ctx, param, value):
        if value is not None and not (math.isfinite(value) and value > 0):
            raise OptivibError(f"{param.opts[0]} {value:g}: expected a number > 0 in {unit}")
        return value
    return check


def _sign(ctx, param, value):
    v = str(value).strip()
    if v in ("+1", "1", "+"):
        return 1.0
    if v in ("-1", "-"):
        return -1.0
    raise OptivibError(f"--sign {value!r}: expected +1 or -1")


def _initial_bias(ctx, param, value):
    if str(value).strip().lower() == "mean":
        return "mean"
    try:
        v = float(value)
    except ValueError:
        raise OptivibError(f"--initial-bias {value!r}: expected a number in m/s^2 or 'mean'") from None
    if not math.isfinite(v):
        raise OptivibError(f"--initial-bias {value!r}: expected a finite number in m/s^2 or 'mean'")
    return v


def _g(v: float) -> str:
    return f"{float(v):.10g}" if math.isfinite(v) else "nan"


@click.command("fuse-imu", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--imu", "imu_csv", required=True, metavar="IMU.csv",
              help="Accelerometer table (t_s + one column per axis), read with optivib.sensors.read_sensor_table.")
@click.option("--axis", required=True, metavar="COLUMN", help="Acceleration column of the IMU table, e.g. az.")
@click.option("--vision", "vision_csv", required=True, metavar="TARGETS.csv",
              help="Vision displacements: targets.csv of optivib track (t_s, column, sigma, valid, target).")
@click.option("--column", default="dy_mm", show_default=True, metavar="NAME",
              help="Displacement column (unit from the suffix: _mm or _m), along the same world axis as --axis.")
@click.option("--sigma-column", default=None, metavar="NAME",
              help="Per-sample sigma column [default: sigma_<column> if present, else sigma_mm / sigma_m].")
@click.option("--target", default=None, metavar="NAME", help="Target name (required if the file holds several).")
@click.option("--offset", "offset_s", type=float, default=0.0, show_default=True, metavar="S", callback=_finite,
              help="Added to the vision times to put them on the IMU clock, s.")
@click.option("--accel-unit", type=click.Choice(("m/s2", "g")), default="m/s2", show_default=True,
              help="Unit of the acceleration column (unless its name has a unit suffix such as _g).")
@click.option("--sign", default="+1", show_default=True, metavar="+1|-1", callback=_sign,
              help="Multiplies the acceleration: -1 when the IMU axis points against the vision axis.")
@click.option("--accel-noise", "accel_noise_m_s2", type=float, default=None, metavar="M_S2",
              callback=_positive("m/s^2"),
              help="White-noise sigma of one acceleration sample, m/s^2 [default: from the record's spectrum, "
                   "0.5-0.9 x Nyquist].")
@click.option("--bias-walk", "bias_walk_m_s3", type=float, default=None, metavar="M_S3",
              callback=_positive("m/s^3/sqrt(Hz)"),
              help="Bias random walk, m/s^3/sqrt(Hz) (the bias wanders ~ M_S3 * sqrt(T) in T s) "
                   "[default: maximum likelihood].")
@click.option("--initial-bias", default="mean", show_default=True, metavar="M_S2|mean", callback=_initial_bias,
              help="Static correction subtracted from the acceleration (gravity component, offset), m/s^2 after "
                   "--sign; 'mean': the record's mean (machine at rest at start and end).")
@click.option("--no-smoother", "no_smoother", is_flag=True,
              help="Causal Kalman filter output only (no Rauch-Tung-Striebel smoothing).")
@click.option("-o", "--output", "output", required=True, metavar="FUSED.csv",
              help="Output CSV; a JSON sidecar with the same stem is written next to it.")
def fuse_imu(imu_csv, axis, vision_csv, column, sigma_column, target, offset_s, accel_unit, sign,
             accel_noise_m_s2, bias_walk_m_s3, initial_bias, no_smoother, output):
    """Fuse a vision displacement with an accelerometer (Kalman filter + RTS smoother).

    The accelerometer column --axis of IMU.csv is the input of a Kalman filter
    with state [displacement, velocity, accelerometer bias]; the valid rows of
    the vision column --column of TARGETS.csv, with their per-sample sigma, are
    its measurements (--offset puts them on the IMU clock).  The vision displacement must be along the same world axis
    as the accelerometer axis (rotate one of them beforehand; --sign flips the
    accelerometer).  The result follows the camera at low frequency (no drift)
    and the accelerometer at high frequency (no camera noise, full rate).

    Writes FUSED.csv at the IMU times: t_s, disp_mm, sigma_mm, vel_m_s,
    bias_m_s2, sigma_vel_m_s, sigma_bias_m_s2, valid; and FUSED.json: the
    settings used (noise parameters and how they were chosen), the consistency
    check (mean normalised innovation squared, ~1 when the noise model fits)
    and the library versions.

    \b
    Examples:
      optivib fuse-imu --imu imu.csv --axis az --accel-unit g --vision run/targets.csv --column dZ_mm -o fused.csv
      optivib fuse-imu --imu imu.csv --axis ay --sign -1 --vision run/targets.csv --column dy_mm \\
          --target tip --offset 0.012 -o fused.csv
    """
    from ..fusion import fuse_imu_vision
    from ..io import atomic_write
    from ..sensors import read_sensor_table

    out_csv = check_output_file(output)
    if out_csv.suffix.lower() == ".json":
        raise OptivibError(f"-o {output}: expected a .csv file name (the .json sidecar is written next to it)")
    out_json = out_csv.with_suffix(".json")

    # all computation first: a bad input writes nothing
    table = read_sensor_table(imu_csv, kind="imu", channels=[axis], accel_unit=accel_unit)
    acc = sign * np.asarray(table.channels[axis], float)
    vis = _read_vision(vision_csv, column, sigma_column, target)
    t_vis = vis["t_s"] + offset_s
    res = fuse_imu_vision(table.t_s, acc, t_vis, vis["disp_m"], vis["sigma_m"], imu_valid=table.valid,
                          accel_noise_m_s2=accel_noise_m_s2, bias_random_walk_m_s3=bias_walk_m_s3,
                          smoother=not no_smoother, initial_bias_m_s2=initial_bias)

    make_output_file_folder(out_csv)
    record = _run_record(imu_csv, axis, vision_csv, vis, offset_s, accel_unit, sign, table, res)
    with contextlib.ExitStack() as stack:
        f = stack.enter_context(atomic_write(out_csv))
        w = csv.writer(f, lineterminator="\n")
        w.writerow(COLUMNS)
        w.writerows([_g(t), _g(1e3 * p), _g(1e3 * s), _g(v), _g(b), _g(sv), _g(sb), str(int(ok))]
                    for t, p, s, v, b, sv, sb, ok in zip(res.t_s, res.disp_m, res.sigma_m, res.vel_m_s,
                                                         res.bias_m_s2, res.sigma_vel_m_s, res.sigma_bias_m_s2,
                                                         res.valid))
        f = stack.enter_context(atomic_write(out_json))
        json.dump(record, f, indent=2, allow_nan=False)
        f.write("\n")

    st = res.settings
    lo, hi = res.nis_interval_95
    click.echo(f"fused {st['n_vision_used']} vision samples ({vis['column']}"
               + (f", target {vis['target']}" if vis["target"] else "")
               + f") with {st['n_imu']} IMU samples ({axis}, {st['fs_imu_hz']:.6g} Hz)"
               + (", smoothed" if st["smoother"] else ", filter only"))
    click.echo(f"accelerometer noise {st['accel_noise_m_s2']:.3g} m/s^2 per sample ({st['accel_noise_source']}); "
               f"bias walk {st['bias_random_walk_m_s3']:.3g} m/s^3/sqrt(Hz) ({st['bias_random_walk_source']})")
    ok = res.valid
    click.echo(f"median sigma {1e3 * float(np.median(res.sigma_m[ok])):.4g} mm; bias "
               f"{float(np.median(res.bias_m_s2[ok])):.4g} m/s^2 (median)")
    click.echo(f"NIS mean {res.nis_mean:.3f} (95 % interval {lo:.3f} to {hi:.3f}): "
               + ("consistent" if res.consistent else "NOT consistent - check the noise model, axis, sign, offset"))
    logger.info("wrote %s and %s", out_csv, out_json)


def _read_vision(path, column: str, sigma_column: str | None, target: str | None) -> dict:
    """Valid rows of ``column`` (one target) of a targets.csv, in m, sorted by time."""
    p = Path(path)
    suffix = next((s for s in sorted(_LENGTH_UNITS, key=len, reverse=True) if column.endswith(s)), None)
    if suffix is None:
        raise OptivibError(f"--column {column}: expected a displacement column in mm or m (suffix _mm or _m)")
    from ..io._csvfile import read_csv_rows

    header, rows = read_csv_rows(p)
    for name in ("t_s", column):
        if name not in header:
            raise OptivibError(f"{p}: no column {name!r}; available: {', '.join(header)}")
    if sigma_column is None:
        candidates = [f"sigma_{column}", "sigma" + suffix]
        sigma_column = next((c for c in candidates if c in header), None)
        if sigma_column is None:
            raise OptivibError(f"{p}: no sigma column for {column!r} (tried {', '.join(candidates)}); "
                               "name it with --sigma-column")
    elif sigma_column not in header:
        raise OptivibError(f"--sigma-column {sigma_column}: no such column in {p}; available: {', '.join(header)}")
    sigma_suffix = next((s for s in sorted(_LENGTH_UNITS, key=len, reverse=True) if sigma_column.endswith(s)), None)
    if sigma_suffix is None:
        raise OptivibError(f"--sigma-column {sigma_column}: expected a column in mm or m (suffix _mm or _m)")
    idx = {h: i for i, h in enumerate(header)}
    width = len(header)

    names = None
    if "target" in idx:
        names = list(dict.fromkeys(r[idx["target"]] for _, r in rows if len(r) == width))
        if target is None:
            if len(names) > 1:
                raise OptivibError(f"{p}: holds targets {', '.join(names)}; choose one with --target")
            target = names[0] if names else None
        elif target not in names:
            raise OptivibError(f"--target {target}: not in {p}; targets: {', '.join(names) or 'none'}")
    elif target is not None:
        raise OptivibError(f"--target {target}: {p} has no 'target' column")

    def num(text, line, name):
        try:
            return float(text)
        except ValueError:
            raise OptivibError(f"{p} line {line}: column {name!r} is {text!r}, expected a number") from None

    t, z, s = [], [], []
    n_rows = 0
    for line, r in rows:
        if len(r) != width:
            raise OptivibError(f"{p} line {line}: {len(r)} fields, the header has {width}")
        if names is not None and r[idx["target"]] != target:
            continue
        n_rows += 1
        if "valid" in idx:
            flag = r[idx["valid"]].strip().lower()
            if flag in _FALSE:
                continue
            if flag not in _TRUE:
                raise OptivibError(f"{p} line {line}: column 'valid' is {r[idx['valid']]!r}, expected 1 or 0")
        tv = num(r[idx["t_s"]], line, "t_s")
        zv = num(r[idx[column]], line, column)
        sv = num(r[idx[sigma_column]], line, sigma_column)
        if not (math.isfinite(tv) and math.isfinite(zv) and math.isfinite(sv)):
            continue
        t.append(tv)
        z.append(zv)
        s.append(sv)
    t_s = np.asarray(t, float)
    order = np.argsort(t_s, kind="stable")
    t_s = t_s[order]
    if t_s.size and (np.diff(t_s) <= 0).any():
        i = int(np.flatnonzero(np.diff(t_s) <= 0)[0])
        raise OptivibError(f"{p}: duplicated time stamp t_s = {t_s[i]:.9g}"
                           + (f" for target {target}" if target else ""))
    if t_s.size < 3:
        raise OptivibError(f"{p}: {t_s.size} valid samples of {column!r}"
                           + (f" for target {target}" if target else "") + ", at least 3 are needed")
    return {"t_s": t_s, "disp_m": np.asarray(z, float)[order] * _LENGTH_UNITS[suffix],
            "sigma_m": np.asarray(s, float)[order] * _LENGTH_UNITS[sigma_suffix],
            "column": column, "sigma_column": sigma_column, "target": target, "n_rows": n_rows,
            "n_valid": int(t_s.size), "path": str(p)}


def _run_record(imu_csv, axis, vision_csv, vis, offset_s, accel_unit, sign, table, res) -> dict:
    """Settings, consistency check and versions: the JSON sidecar."""
    from ..io._tables import package_versions, to_jsonable


    used = res.vis_used
    return to_jsonable({
        "command": "fuse-imu",
        "imu": {"path": str(imu_csv), "axis": axis, "accel_unit": accel_unit,
                "source_unit": table.source_units.get(axis), "sign": int(sign), "fs_hz": table.fs_hz,
                "n_samples": len(table), "n_invalid": int((~table.valid).sum()), "gaps_s": list(table.gaps)},
        "vision": {"path": str(vision_csv), "column": vis["column"], "sigma_column": vis["sigma_column"],
                   "target": vis["target"], "offset_s": offset_s, "n_rows": vis["n_rows"],
                   "n_valid": vis["n_valid"], "n_used": int(used.sum()),
                   "rms_innovation_mm": 1e3 * float(np.sqrt(np.mean(res.innovation_m[used] ** 2))),
                   "median_sigma_mm": 1e3 * float(np.median(vis["sigma_m"]))},
        "columns": list(COLUMNS),
        "settings": res.settings,
        "nis_mean": res.nis_mean,
        "nis_interval_95": list(res.nis_interval_95),
        "consistent": res.consistent,
        "median_sigma_mm": 1e3 * float(np.median(res.sigma_m[res.valid])) if res.valid.any() else None,
        "versions": package_versions(("optivib", "numpy", "scipy")),
    })
