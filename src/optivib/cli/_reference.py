"""``optivib reference``: the contact-sensor TCP reference (encoders + kinematic model + IMU vibration)."""

from __future__ import annotations

import contextlib
import json
import math

import click

from .._errors import OptivibError


@click.command("reference", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--encoders", "encoders_path", required=True, metavar="ENCODERS.CSV",
              help="Joint angles: t_s and one column per joint of the model.")
@click.option("--imu", "imu_path", required=True, metavar="IMU.CSV", help="Accelerometer: t_s, ax, ay, az.")
@click.option("--model", required=True, metavar="concrete-pump|FILE.yaml", help="Kinematic model (D-H).")
@click.option("--band", nargs=2, type=float, required=True, metavar="LO_HZ HI_HZ", help="Vibration band.")
@click.option("--order", type=int, default=4, show_default=True, help="Butterworth band-pass order.")
@click.option("--axis", "axes", multiple=True, metavar="NAME",
              help="Accelerometer column(s): three (ax, ay, az) are rotated into the world frame; one is taken "
                   "as vertical, as measured [default: ax ay az].")
@click.option("--stationary", nargs=2, type=float, metavar="T0 T1", help="Interval at rest, s [default: detected].")
@click.option("--angle-unit", type=click.Choice(["deg", "rad"]), default="deg", show_default=True,
              help="Unit of the encoder angles.")
@click.option("--accel-unit", type=click.Choice(["m/s2", "g"]), default="m/s2", show_default=True,
              help="Unit of the accelerations.")
@click.option("--imu-link", type=int, metavar="K", help="Link frame the IMU is fixed to [default: the last].")
@click.option("--mount-rpy-deg", nargs=3, type=float, default=(0.0, 0.0, 0.0), show_default=True,
              metavar="R P Y", help="The IMU's rotation on its link.")
@click.option("--no-rotation", is_flag=True,
              help="Do not rotate the IMU axes into the world frame (the paper's way; needs --method paper).")
@click.option("--method", type=click.Choice(["complementary", "paper"]), default="complementary", show_default=True,
              help="complementary: encoders below a crossover, IMU above it, nothing counted twice; paper: "
                   "rigid FK + band-passed IMU displacement (Yang et al.), which counts the rigid motion's "
                   "content inside the band twice.")
@click.option("--crossover", "crossover_hz", type=float, metavar="HZ",
              help="--method complementary: the crossover [default: where the encoders' and the IMU's noise "
                   "spectra cross, at most the band's low edge].")
@click.option("-o", "--output", "output", required=True, metavar="REF.CSV", help="Reference TCP table to write.")
def reference(encoders_path, imu_path, model, band, order, axes, stationary, angle_unit, accel_unit, imu_link,
              mount_rpy_deg, no_rotation, method, crossover_hz, output):
    """TCP reference from joint encoders and the kinematic model plus the IMU (Yang et al., Section 4.3).

    --method complementary (default): the encoders carry the motion below a
    crossover, the IMU above it (its acceleration minus the FK-predicted
    one, double-integrated); --method paper: rigid FK + band-passed IMU
    displacement.

    Writes REF.CSV: t_s, X_mm, Y_mm, Z_mm (rigid + vibration), X_rigid_mm,
    Y_rigid_mm, Z_rigid_mm, X_vib_mm, Y_vib_mm, Z_vib_mm, within_limits, on the
    encoder time base inside the IMU's span, and REF.json (settings, versions).

    \b
    Example:
      optivib reference --encoders enc.csv --imu imu.csv --model concrete-pump --band 0.5 20 -o ref.csv
    """
    from ..io import atomic_write
    from ..io._tables import to_jsonable, versions
    from ..kinematics import load_model
    from ..kinematics._reference import reference_tcp, write_reference_rows
    from ..sensors import read_sensor_table
    from .options import check_output_file, make_output_file_folder

    out = check_output_file(output)
    lo, hi = band
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo < hi):
        raise OptivibError(f"--band {lo:g} {hi:g}: expected 0 < LO_HZ < HI_HZ")
    chain = load_model(model)
    axes = list(axes) or ["ax", "ay", "az"]
    enc = read_sensor_table(encoders_path, kind="encoder", channels=list(chain.joint_names), angle_unit=angle_unit)
    imu = read_sensor_table(imu_path, kind="imu", channels=axes, accel_unit=accel_unit)
    if crossover_hz is not None and method != "complementary":
        raise OptivibError("--crossover: only used with --method complementary")
    if no_rotation and method == "complementary":
        raise OptivibError("--no-rotation: the complementary reference rotates the IMU axes into the world frame; "
                           "use --method paper")
    ref = reference_tcp(enc, imu, chain, band_hz=(lo, hi), axes=axes, stationary_s=stationary, imu_link=imu_link,
                        mount_rpy_deg=mount_rpy_deg, order=order, rotate=not no_rotation, method=method,
                        crossover_hz=crossover_hz)
    sidecar = out.with_suffix(".json")
    # both files are renamed into place only when both are complete
    with contextlib.ExitStack() as stack:
        f = stack.enter_context(atomic_write(make_output_file_folder(out)))
        write_reference_rows(f, ref)
        f = stack.enter_context(atomic_write(sidecar))
        json.dump(to_jsonable({"command": "reference", "encoders": str(encoders_path), "imu": str(imu_path),
                               **ref.settings, "samples": int(ref.t_s.size),
                               "outside_limits": int((~ref.within_limits).sum()), "versions": versions()}),
                  f, indent=2)
        f.write("\n")
    how = (f"complementary, crossover {min(ref.settings['crossover_hz']):.3g} Hz" if method == "complementary"
           else "paper")
    click.echo(f"{ref.t_s.size} samples ({ref.t_s[0]:.3f}-{ref.t_s[-1]:.3f} s); {how}; vibration "
               f"{'rotated into the world frame' if ref.rotated else 'along the measured axis'}; "
               f"Z_vib RMS {1000 * float(ref.xyz_vib_m[:, 2].std()):.3g} mm; wrote {out}, {sidecar}")
