"""``optivib kinematics``: the rigid TCP pose from joint encoders by D-H forward kinematics (thin
wrapper over :func:`optivib.sensors.read_sensor_table` and :func:`optivib.kinematics.load_model`)."""

from __future__ import annotations

import csv
import logging

import click

from .._errors import OptivibError
from .options import check_output_file, make_output_file_folder

logger = logging.getLogger(__name__)

#: columns of tcp.csv
COLUMNS = ("t_s", "X_mm", "Y_mm", "Z_mm", "qx", "qy", "qz", "qw", "within_limits", "violated")
#: column-name suffixes that carry a length unit (read_sensor_table converts them itself)
_LENGTH_SUFFIXES = ("_mm", "_m")


def _joint_map(values, joint_names: tuple[str, ...]) -> dict[str, str]:
    """``--joint NAME=COLUMN`` options -> {joint: column} for every joint (default: column = joint name)."""
    mapping = {name: name for name in joint_names}
    given: dict[str, str] = {}
    for text in values:
        name, sep, column = text.partition("=")
        name, column = name.strip(), column.strip()
        if not sep or not name or not column:
            raise OptivibError(f"--joint {text!r}: expected NAME=COLUMN, e.g. --joint phi1=boom1_deg")
        if name not in mapping:
            raise OptivibError(f"--joint {text!r}: the model has no joint {name!r}; joints: "
                               f"{', '.join(joint_names)}")
        if name in given:
            raise OptivibError(f"--joint {text!r}: joint {name!r} is mapped twice")
        given[name] = column
        mapping[name] = column
    columns = list(mapping.values())
    dup = next((c for c in columns if columns.count(c) > 1), None)
    if dup is not None:
        joints = [j for j, c in mapping.items() if c == dup]
        raise OptivibError(f"--joint: column {dup!r} is used for joints {', '.join(joints)}; expected one "
                           "column per joint")
    return mapping


def _fmt(v: float) -> str:
    return f"{float(v):.12g}"


@click.command("kinematics", context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("encoders_csv", metavar="ENCODERS.csv")
@click.option("--model", "model", required=True, metavar="PRESET|FILE.yaml",
              help="Kinematic model: a preset (concrete-pump, crane-6dof) or a D-H model file (YAML).")
@click.option("--angle-unit", type=click.Choice(("deg", "rad")), default="deg", show_default=True,
              help="Unit of the revolute joint columns (a column named ..._deg or ..._rad carries its own).")
@click.option("--length-unit", type=click.Choice(("mm", "m")), default="mm", show_default=True,
              help="Unit of prismatic joint columns (a column named ..._mm or ..._m carries its own).")
@click.option("--joint", "joints", multiple=True, metavar="NAME=COLUMN",
              help="Read joint NAME from column COLUMN (repeatable) [default: columns named as the joints].")
@click.option("--time-column", default="t_s", show_default=True, metavar="NAME",
              help="Time column (unit from the suffix _s, _ms, _us, _ns).")
@click.option("-o", "--output", "output", required=True, metavar="TCP.csv", help="Result file to write (CSV).")
def kinematics(encoders_csv, model, angle_unit, length_unit, joints, time_column, output):
    """TCP pose from joint encoders by D-H forward kinematics.

    ENCODERS.csv has a header row, a time column (t_s) and one column per
    joint of the model, named as the joints (concrete-pump: phi0, phi1,
    phi2, phi3; crane-6dof: rotation, lift, tilt, wrist1, wrist2, wrist3;
    other names with --joint NAME=COLUMN), and optionally a valid column
    (0 = skip the row).

    Writes TCP.csv: t_s, X_mm, Y_mm, Z_mm (TCP position in the model's world
    frame), qx, qy, qz, qw (unit quaternion of the TCP orientation, scalar
    last, qw >= 0), within_limits (1 or 0) and violated (the joints beyond
    their limits, separated by ';').  Joint values beyond the model's limits
    are flagged and warned about, not refused.  Rows with a missing or
    non-finite joint value, or valid = 0, get NaN for the pose (and are not
    flagged as beyond the limits).

    \b
    Examples:
      optivib kinematics encoders.csv --model concrete-pump -o tcp.csv
      optivib kinematics log.csv --model my-crane.yaml --angle-unit rad \\
          --joint rotation=slew_rad --joint lift=boom1_rad -o tcp.csv
    """
    import numpy as np

    from ..io import atomic_write
    from ..kinematics import load_model
    from ..sensors import read_sensor_table

    out = check_output_file(output)
    chain = load_model(model)
    mapping = _joint_map(joints, chain.joint_names)
    columns = [mapping[j] for j in chain.joint_names]
    units = {}
    for lk, col in zip(chain.links, columns):
        if lk.kind == "prismatic" and not col.lower().endswith(_LENGTH_SUFFIXES):
            units[col] = length_unit
    try:
        table = read_sensor_table(encoders_csv, kind="encoder", channels=columns, angle_unit=angle_unit,
                                  units=units, time_column=time_column)
    except OptivibError as exc:
        if "no column" in str(exc) and "time column" not in str(exc):
            missing = [f"{j}" + (f" (column {c})" if c != j else "") for j, c in mapping.items()
                       if f"'{c}'" in str(exc)]
            raise OptivibError(f"{exc}; model {chain.name} needs joints {', '.join(chain.joint_names)}"
                               + (f", missing: {', '.join(missing)}" if missing else "")
                               + " (map other column names with --joint NAME=COLUMN)") from None
        raise
    expected = {"revolute": "rad", "prismatic": "m"}
    for lk, col in zip(chain.links, columns):
        if table.units.get(col) != expected[lk.kind]:
            what = "an angle" if lk.kind == "revolute" else "a length"
            raise OptivibError(f"{encoders_csv}: column {col!r} is read as {table.source_units.get(col)!r} "
                               f"but joint {lk.name} is {lk.kind} (expected {what}); rename the column")

    q = np.column_stack([table.channels[c] for c in columns])
    q[~table.valid] = np.nan
    tcp = chain.fk(q)
    pos_mm = tcp.position_m * 1e3
    quat = tcp.quaternion_xyzw
    violated = tcp.violated()

    n, n_out = len(table), int(np.count_nonzero(~tcp.within_limits))
    if n_out:
        per_joint = ", ".join(f"{name}: {int(k)}" for name, k in zip(chain.joint_names, tcp.violations.sum(axis=0))
                              if k)
        first = int(np.flatnonzero(~tcp.within_limits)[0])
        logger.warning("%s: %d of %d samples have joint values beyond the limits of model %s (%s; first at "
                       "t_s = %.6g); flagged in within_limits/violated", encoders_csv, n_out, n, chain.name,
                       per_joint, table.t_s[first])

    with atomic_write(make_output_file_folder(out)) as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(COLUMNS)
        for i in range(n):
            w.writerow([repr(float(table.t_s[i])), *(_fmt(v) for v in pos_mm[i]), *(_fmt(v) for v in quat[i]),
                        str(int(tcp.within_limits[i])), violated[i]])
    n_invalid = int(np.count_nonzero(~table.valid))
    click.echo(f"{out}: {n} samples, model {chain.name} ({chain.world_frame} frame), "
               f"{n_out} beyond joint limits, {n_invalid} invalid")
