"""``optivib imu``: vibration displacement from an accelerometer (thin wrapper over
:func:`optivib.sensors.read_sensor_table`, :func:`optivib.sensors.static_interval`,
:func:`optivib.sensors.integrate_displacement` and the rotations of :mod:`optivib.sensors`)."""

from __future__ import annotations

import contextlib
import json
import logging
import math
from pathlib import Path

import click

from .._errors import OptivibError
from .options import check_output_file, make_output_file_folder

logger = logging.getLogger(__name__)

#: columns of the output CSV
COLUMNS = ("t_s", "acc_m_s2", "vel_m_s", "disp_mm", "valid", "reason")
#: quaternion columns of the orientation file (R_world_tcp, scalar last)
QUATERNION_COLUMNS = ("qx", "qy", "qz", "qw")
WORLD_AXES = ("X", "Y", "Z")


def _finite(ctx, param, value):
    if value is None:
        return value
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if not math.isfinite(v):
            raise OptivibError(f"{param.opts[0]} {v:g}: expected a finite number")
    return value


def _positive(ctx, param, value):
    if value is not None and not (math.isfinite(value) and value > 0):
        raise OptivibError(f"{param.opts[0]} {value:g}: expected a number > 0")
    return value


@click.command("imu", context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("imu_csv", metavar="IMU.csv")
@click.option("--axis", "axes", multiple=True, required=True, metavar="COLUMN",
              help="Acceleration column (repeatable).  One axis, used as measured; or, with --orientation or "
                   "--mount-rpy-deg, the sensor's x, y and z axes in this order.")
@click.option("--band", nargs=2, type=float, required=True, metavar="LO_HZ HI_HZ", callback=_finite,
              help="Pass band of the Butterworth filter and of the integration, Hz (0 < LO < HI < fs/2).")
@click.option("--order", type=int, default=4, show_default=True, metavar="N",
              help="Butterworth order (applied forward and backward: zero phase).")
@click.option("--stationary", nargs=2, type=float, default=None, metavar="T0_S T1_S", callback=_finite,
              help="Interval in which the sensor stood still (static initialisation) [default: detected].")
@click.option("--accel-unit", type=click.Choice(("m/s2", "g")), default="m/s2", show_default=True,
              help="Unit of the acceleration columns.")
@click.option("--mount-rpy-deg", "mount_rpy", nargs=3, type=float, default=None, metavar="R P Y",
              callback=_finite,
              help="Mounting of the IMU: roll, pitch, yaw in degrees, R = Rz(Y) Ry(P) Rx(R), mapping sensor "
                   "axes into the TCP frame (with --orientation) or the world frame (without).")
@click.option("--orientation", "orientation_csv", default=None, metavar="TCP.CSV",
              help="TCP orientation over time: CSV with t_s, qx, qy, qz, qw (R_world_tcp, as written by the "
                   "kinematics); slerp-interpolated to the IMU samples.")
@click.option("--world-axis", type=click.Choice(WORLD_AXES, case_sensitive=False), default=None,
              help="World axis to integrate after rotating (with --orientation / --mount-rpy-deg) [default: Z].")
@click.option("--time-column", default="t_s", show_default=True, metavar="NAME", help="Time column of IMU.csv.")
@click.option("--taper", "taper_s", type=float, default=None, metavar="S", callback=_finite,
              help="Cosine taper at each end, s [default: 1 / LO_HZ]; these samples are flagged 'edge'.")
@click.option("--pad", type=click.Choice(("zero", "reflect")), default="zero", show_default=True,
              help="End treatment before the FFT (zero: taper and zero-pad, far more accurate).")
@click.option("--window", "window_s", type=float, default=1.0, show_default=True, metavar="S",
              callback=_positive, help="Window of the stationarity test and the noise estimate, s.")
@click.option("-o", "--output", "output", required=True, metavar="VIB.csv",
              help="Output CSV (t_s, acc_m_s2, vel_m_s, disp_mm, valid, reason); VIB.json is written beside it.")
@click.option("--plot", "plot", default=None, metavar="VIB.png", help="Also write a figure (format from the suffix).")
def imu(imu_csv, axes, band, order, stationary, accel_unit, mount_rpy, orientation_csv, world_axis, time_column,
        taper_s, pad, window_s, output, plot):
    """Vibration displacement from the accelerometer columns of IMU.csv.

    Subtracts the static mean (gravity + bias) of an interval in which the
    sensor stood still (--stationary, or detected), band-passes with a
    zero-phase Butterworth filter and integrates twice in the frequency
    domain (V = A / (i 2 pi f), D = A / (i 2 pi f)^2 inside the band, zero
    outside).  With --orientation and/or --mount-rpy-deg the three measured
    axes are first rotated into the world frame and the --world-axis
    component is integrated.

    Writes VIB.csv (t_s, acc_m_s2, vel_m_s, disp_mm, valid, reason; valid is
    0 for samples filled across invalid input and within the taper at each
    end), VIB.json (settings, static initialisation, band, versions) and,
    with --plot, a figure.  Nothing is written if anything fails.

    \b
    Examples:
      optivib imu imu.csv --axis az --band 0.5 40 -o vib.csv
      optivib imu imu.csv --axis ax --axis ay --axis az --accel-unit g --band 0.5 40 \\
          --orientation tcp.csv --mount-rpy-deg 0 90 0 --stationary 0 8 -o vib.csv --plot vib.png
    """
    import numpy as np

    from ..report._figure import figure_format
    from ..report._imu_plots import plot_imu_vibration
    from ..sensors import (integrate_displacement, mount_rotation, orientation_from_quaternions,
                           read_sensor_table, rotate_to_world, static_interval)

    axes = list(axes)
    rotate = orientation_csv is not None or mount_rpy is not None
    if len(set(axes)) != len(axes):
        raise OptivibError(f"--axis {' '.join(axes)}: each axis may be given once")
    if rotate and len(axes) != 3:
        raise OptivibError(f"--axis given {len(axes)} times: rotating into the world frame needs the sensor's "
                           "x, y and z axes in this order (--axis ax --axis ay --axis az)")
    if not rotate and len(axes) != 1:
        raise OptivibError(f"--axis given {len(axes)} times: without --orientation or --mount-rpy-deg give "
                           "exactly one axis (it is used as measured)")
    if world_axis is not None and not rotate:
        raise OptivibError("--world-axis: only used with --orientation or --mount-rpy-deg")
    world_axis = (world_axis or "Z").upper()
    if order < 1 or order > 10:
        raise OptivibError(f"--order {order}: expected an integer from 1 to 10")
    lo, hi = band
    if not 0 < lo < hi:
        raise OptivibError(f"--band {lo:g} {hi:g}: expected 0 < LO_HZ < HI_HZ")
    if stationary is not None and not stationary[0] < stationary[1]:
        raise OptivibError(f"--stationary {stationary[0]:g} {stationary[1]:g}: expected T0_S < T1_S")
    if taper_s is not None and taper_s < 0:
        raise OptivibError(f"--taper {taper_s:g}: expected a length >= 0 in s")
    out_csv = check_output_file(output)
    if out_csv.suffix.lower() == ".json":
        raise OptivibError(f"-o {output}: expected a .csv name (the .json sidecar is written beside it)")
    out_json = out_csv.with_suffix(".json")
    plot_path, plot_fmt = None, None
    if plot is not None:
        plot_path = check_output_file(plot, "--plot")
        plot_fmt = figure_format(plot_path)
        if plot_path.resolve() in (out_csv.resolve(), out_json.resolve()):
            raise OptivibError(f"--plot {plot}: the same file as an output")

    # all computation first: a bad input leaves nothing behind
    table = read_sensor_table(imu_csv, channels=axes, time_column=time_column,
                              units={a: accel_unit for a in axes}, kind="generic")
    acc = np.column_stack([table.column(a) for a in axes])
    valid = table.valid
    t = table.t_s
    mount = mount_rotation(mount_rpy) if mount_rpy is not None else None
    if rotate:
        if orientation_csv is not None:
            otab = read_sensor_table(orientation_csv, channels=list(QUATERNION_COLUMNS), time_column="t_s",
                                     kind="generic")
            if not otab.valid.all():
                logger.warning("%s: %d invalid orientation rows skipped", orientation_csv,
                               int(np.count_nonzero(~otab.valid)))
                otab = otab.select(otab.valid)
            q = np.column_stack([otab.column(c) for c in QUATERNION_COLUMNS])
            try:
                R = orientation_from_quaternions(t, otab.t_s, q)
            except OptivibError as exc:
                raise OptivibError(f"--orientation {orientation_csv}: {exc}") from None
            if mount is not None:
                R = R @ mount
        else:
            R = mount
        acc3 = rotate_to_world(acc, R)
        k = WORLD_AXES.index(world_axis)
        signal = acc3[:, k]
    else:
        acc3 = acc[:, 0]
        signal = acc3
    static = static_interval(t, acc3, interval_s=stationary, window_s=window_s, valid=valid)
    mean = float(np.atleast_1d(static.mean_m_s2)[WORLD_AXES.index(world_axis) if rotate else 0])
    vib = integrate_displacement(t, signal, (lo, hi), order=order, static=static if not rotate else mean,
                                 taper_s=taper_s, pad=pad, valid=valid)
    label = f"world {world_axis}" if rotate else axes[0]
    fig = plot_imu_vibration(vib, title=f"{Path(imu_csv).name}: {label}, band {lo:g}-{hi:g} Hz") if plot else None
    ok = vib.valid
    disp_mm = vib.disp_mm
    summary = {
        "n_valid": int(np.count_nonzero(ok)),
        "disp_rms_mm": float(np.sqrt(np.mean(disp_mm[ok] ** 2))) if ok.any() else None,
        "disp_max_abs_mm": float(np.max(np.abs(disp_mm[ok]))) if ok.any() else None,
    }
    record = _run_record(imu_csv, table, axes, accel_unit, time_column, vib, static, mean, rotate, mount_rpy,
                         orientation_csv, world_axis, window_s, summary, out_csv, plot_path)

    from ..io import atomic_path, atomic_write
    from ..io._csvfile import write_csv_table
    from ..io._tables import to_jsonable

    make_output_file_folder(out_csv)
    if plot_path is not None:
        make_output_file_folder(plot_path)
    with contextlib.ExitStack() as stack:
        f = stack.enter_context(atomic_write(out_csv))
        write_csv_table(f, COLUMNS, (vib.t_s, vib.acc_m_s2, vib.vel_m_s, disp_mm, ok, vib.reason),
                        ("%.9g", "%.9g", "%.9g", "%.9g", "%d", "%s"))
        f = stack.enter_context(atomic_write(out_json))
        json.dump(to_jsonable(record), f, indent=2, allow_nan=False)
        f.write("\n")
        if fig is not None:
            png = stack.enter_context(atomic_path(plot_path))
            fig.savefig(png, format=plot_fmt, dpi=120)

    how = "detected" if static.detected else "given"
    click.echo(f"static: {static.t0_s:.6g} to {static.t1_s:.6g} s ({how}), mean {mean:.6g} m/s2 subtracted, "
               f"noise {static.noise_m_s2:.3g} m/s2")
    if summary["n_valid"]:
        click.echo(f"displacement ({label}, {lo:g}-{hi:g} Hz): RMS {summary['disp_rms_mm']:.4g} mm, "
                   f"peak {summary['disp_max_abs_mm']:.4g} mm over {summary['n_valid']} valid samples")
    logger.info("wrote %s, %s%s", out_csv, out_json, f", {plot_path}" if plot_path else "")


def _run_record(imu_csv, table, axes, accel_unit, time_column, vib, static, mean, rotate, mount_rpy,
                orientation_csv, world_axis, window_s, summary, out_csv, plot_path) -> dict:
    """Settings actually used, static initialisation and library versions, written as the .json sidecar."""
    from ..io._tables import package_versions


    return {
        "command": "imu",
        "input": str(imu_csv),
        "time_column": time_column,
        "axes": list(axes),
        "accel_unit": accel_unit,
        "n_samples": len(table),
        "n_invalid_input": int((~table.valid).sum()),
        "fs_hz": vib.fs_hz,
        "jitter": table.jitter,
        "gaps": [list(g) for g in table.gaps],
        "resampled": vib.resampled,
        "n_interpolated": vib.n_interpolated,
        "band_hz": list(vib.band_hz),
        "order": vib.order,
        "method": "frequency-domain double integration (Yang et al. Eq. 7-8) after zero-phase Butterworth band-pass",
        "pad": vib.pad,
        "taper_s": vib.taper_s,
        "frame": {
            "rotated": rotate,
            "mount_rpy_deg": list(mount_rpy) if mount_rpy is not None else None,
            "mount_convention": "R = Rz(yaw) Ry(pitch) Rx(roll); v_carrier = R v_sensor",
            "orientation": str(orientation_csv) if orientation_csv is not None else None,
            "world_axis": world_axis if rotate else None,
        },
        "static": {
            "t0_s": static.t0_s, "t1_s": static.t1_s, "detected": static.detected,
            "window_s": window_s,
            "frame": "world" if rotate else "sensor",
            "mean_m_s2": static.mean_m_s2, "std_m_s2": static.std_m_s2,
            "sigma_mean_m_s2": static.sigma_mean_m_s2,
            "noise_m_s2": static.noise_m_s2, "drift_m_s2": static.drift_m_s2, "std_ratio": static.std_ratio,
            "n_samples": static.n_samples, "subtracted_m_s2": mean,
        },
        "result": {**summary, "output": str(out_csv), "plot": str(plot_path) if plot_path else None},
        "versions": package_versions(("optivib", "numpy", "scipy", "matplotlib")),
    }
