"""``optivib pose``: 6-DOF marker pose per frame, a thin wrapper over :func:`optivib.pose.marker_poses`.

Output (generic pose CSV, camera frame): ``t_s,x_m,y_m,z_m,qx,qy,qz,qw,valid,reason`` (the layout of
:func:`optivib.pose.write_pose_csv`: quaternion scalar-last, invalid rows with empty pose cells), then the
standard deviations ``sigma_x_m,sigma_y_m,sigma_z_m,sigma_rx_rad,sigma_ry_rad,sigma_rz_rad``, the 21
unique covariance entries ``cov_<a>_<b>`` (upper triangle, row by row, order x, y, z, rx, ry, rz; units
m^2, m rad, rad^2; ``dr`` a small rotation applied in the camera frame), ``reproj_rms_px`` and ``n_points``.
"""

from __future__ import annotations

import csv
import logging

import click

from .._errors import OptivibError
from .options import check_output_file, make_output_file_folder

logger = logging.getLogger(__name__)

_AXES = ("x", "y", "z", "rx", "ry", "rz")
_UNIT = {"x": "m", "y": "m", "z": "m", "rx": "rad", "ry": "rad", "rz": "rad"}


def _cov_name(a: str, b: str) -> str:
    ua, ub = _UNIT[a], _UNIT[b]
    unit = f"{ua}2" if ua == ub else f"{ua}_{ub}"
    return f"cov_{a}_{b}_{unit}"


SIGMA_COLUMNS = tuple(f"sigma_{a}_{_UNIT[a]}" for a in _AXES)
COV_COLUMNS = tuple(_cov_name(_AXES[i], _AXES[j]) for i in range(6) for j in range(i, 6))
COLUMNS = ("t_s", "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw", "valid", "reason",
           *SIGMA_COLUMNS, *COV_COLUMNS, "reproj_rms_px", "n_points")


def write_marker_pose_csv(path, traj) -> None:
    """Write a :func:`~optivib.pose.marker_poses` trajectory with its covariance (module docstring), atomically."""
    import numpy as np

    from ..io import atomic_write

    iu = np.triu_indices(6)
    rms = traj.meta.get("reproj_rms_px", np.full(traj.n, np.nan))
    npts = traj.meta.get("n_points", np.zeros(traj.n, int))
    with atomic_write(path) as fh:
        w = csv.writer(fh, lineterminator="\n")
        w.writerow(COLUMNS)
        for k in range(traj.n):
            if traj.valid[k]:
                C = traj.cov[k]
                cells = ([f"{v:.9f}" for v in traj.position_m[k]] + [f"{v:.9f}" for v in traj.quat_xyzw[k]])
                extra = ([f"{v:.6g}" for v in np.sqrt(np.diag(C))] + [f"{v:.6g}" for v in C[iu]]
                         + [f"{rms[k]:.6g}"])
            else:
                cells, extra = [""] * 7, [""] * (6 + 21 + 1)
            w.writerow([f"{traj.t_s[k]:.9f}", *cells, int(bool(traj.valid[k])), traj.reason[k], *extra,
                        int(npts[k])])


@click.command("pose", context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("video", metavar="VIDEO")
@click.option("--camera", "camera_path", required=True, metavar="CAMERA.YAML",
              help="Calibrated camera (from optivib calibrate).")
@click.option("--marker", type=click.Choice(["checkerboard", "charuco", "aruco", "apriltag"]), required=True,
              help="Kind of marker.")
@click.option("--board", metavar="COLSxROWS", help="Checkerboard: inner corners; ChArUco: squares.")
@click.option("--square", "square_mm", type=float, metavar="MM", help="Checkerboard / ChArUco: square side, mm.")
@click.option("--marker-size", "marker_mm", type=float, metavar="MM",
              help="ArUco / AprilTag: side of the black square, mm; ChArUco: side of its markers.")
@click.option("--dictionary", metavar="NAME",
              help="cv2.aruco dictionary [default: DICT_4X4_50; apriltag: DICT_APRILTAG_36h11].")
@click.option("--id", "marker_id", type=int, metavar="N", help="ArUco / AprilTag id to follow [default: lowest seen].")
@click.option("--corner-sigma", "corner_sigma_px", type=float, metavar="PX",
              help="Corner noise for the covariance [default: pooled from the residuals].")
@click.option("--fps", "fps_hz", type=float, metavar="HZ", help="Override the frame rate (time base), Hz.")
@click.option("-o", "--output", "output", required=True, metavar="POSE.csv", help="Result file (CSV).")
@click.pass_context
def pose(ctx, video, camera_path, marker, board, square_mm, marker_mm, dictionary, marker_id, corner_sigma_px,
         fps_hz, output):
    """6-DOF marker pose per frame in the camera frame (IPPE PnP, flip resolved, covariance).

    VIDEO is a video file, a folder of images or a .npy stack.  Writes
    POSE.csv: t_s, x_m, y_m, z_m (marker origin in the camera frame: x right,
    y down, z along the optical axis), qx, qy, qz, qw (marker -> camera,
    scalar last), valid, reason (ok, not_found, ambiguous), the six
    standard deviations sigma_x_m ... sigma_rz_rad, the 21 covariance
    entries, reproj_rms_px and n_points.

    \b
    Examples:
      optivib pose clip.mp4 --camera camera.yaml --marker checkerboard --board 6x5 --square 20 -o pose.csv
      optivib pose frames/ --camera camera.yaml --marker aruco --marker-size 40 --id 7 --fps 100 -o pose.csv
    """
    from pathlib import Path

    from ..calib import CameraModel
    from ..pose import marker_poses
    from ._progress import progress_for

    out = check_output_file(output)
    if not Path(camera_path).is_file():
        raise OptivibError(f"--camera {camera_path}: no such file")
    camera = CameraModel.from_yaml(camera_path)
    bar = progress_for(ctx.obj)
    try:
        traj = marker_poses(video, camera, marker=marker, board=board, square_mm=square_mm, marker_mm=marker_mm,
                            dictionary=dictionary, marker_id=marker_id, fps_hz=fps_hz,
                            corner_sigma_px=corner_sigma_px, progress=bar)
    finally:
        bar.close()
    if not traj.valid.any():
        n_amb = int((traj.reason == "ambiguous").sum())
        what = f"{n_amb} ambiguous" if n_amb else "never found"
        raise OptivibError(f"{video}: marker ({marker}) {what} in {traj.n} frames; nothing written")
    write_marker_pose_csv(make_output_file_folder(out), traj)
    logger.info("%s: %d of %d frames valid; corner sigma %.3g px", out, int(traj.valid.sum()), traj.n,
                traj.meta["corner_sigma_px"])
