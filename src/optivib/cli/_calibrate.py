"""``optivib calibrate``: camera intrinsics from checkerboard images (thin wrapper over
:func:`optivib.calib.calibrate_camera`)."""

from __future__ import annotations

import math

import click

from .._errors import OptivibError
from ._progress import progress_for
from .options import check_output_file, expand_images, make_output_file_folder


def _positive_float(ctx, param, value):
    if value is not None and not (math.isfinite(value) and value > 0):
        raise OptivibError(f"--{param.name} {value:g}: expected a positive number")
    return value


def _int_range(lo: int, hi: int | None):
    def check(ctx, param, value):
        if value is not None and (value < lo or (hi is not None and value > hi)):
            rng = f"{lo}..{hi}" if hi is not None else f">= {lo}"
            raise OptivibError(f"--{param.name.replace('_', '-')} {value}: expected an integer {rng}")
        return value
    return check


@click.command("calibrate", context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("images", nargs=-1, required=True, metavar="IMAGES...")
@click.option("--board", "board", required=True, metavar="COLSxROWS",
              help="Inner corners of the checkerboard, e.g. 9x6 (squares minus one in each direction).")
@click.option("--square", "square", type=float, required=True, metavar="MM", callback=_positive_float,
              help="Side of one square, mm.")
@click.option("-o", "--output", "output", required=True, metavar="PATH",
              help="Camera file to write (OpenCV YAML), e.g. camera.yaml.")
@click.option("--fix-aspect-ratio", is_flag=True, help="Estimate a single focal length (fx = fy).")
@click.option("--zero-tangent", is_flag=True, help="Fix the tangential distortion p1 = p2 = 0.")
@click.option("--radial", type=int, default=3, show_default=True, metavar="N", callback=_int_range(0, 6),
              help="Radial distortion coefficients to estimate, 0-6 (2: k1 k2; 3: k1 k2 k3; "
                   "4-6: OpenCV's rational model).")
@click.option("--subpix-window", type=int, default=5, show_default=True, metavar="PX", callback=_int_range(1, None),
              help="Half-size of the sub-pixel corner search window, px (OpenCV winSize; 5 = 11x11 px).")
@click.option("--plot", "plot", default=None, metavar="PATH",
              help="Per-view error chart [default: <output stem>_per_view_errors.png next to the output].")
@click.pass_context
def calibrate(ctx: click.Context, images, board, square, output, fix_aspect_ratio, zero_tangent, radial,
              subpix_window, plot):
    """Calibrate a camera from checkerboard IMAGES (Zhang's method via OpenCV).

    IMAGES are files, folders (their image files) or glob patterns, taken in
    natural order.  Views where the board is not found are skipped with a
    warning.  Writes the camera file (-o) and a per-view reprojection-error
    bar chart (--plot); prints a summary to stdout.

    \b
    Example:
      optivib calibrate calib/*.png --board 9x6 --square 25 -o camera.yaml
    """
    from ..calib import calibrate_camera
    from ..detect import parse_board
    from ..report import plot_per_view_errors
    from ..report._figure import figure_format

    board_size = parse_board(board)
    out = check_output_file(output, "-o")
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise OptivibError(f"-o {out}: expected a .yaml or .yml camera file name")
    plot_path = check_output_file(out.with_name(f"{out.stem}_per_view_errors.png") if plot is None else plot,
                                  "--plot")
    figure_format(plot_path)
    if plot_path.resolve() == out.resolve():
        raise OptivibError(f"--plot {plot_path}: same path as -o")
    files = expand_images(images)

    bar = progress_for(ctx.obj, "views")
    try:
        result = calibrate_camera(files, board_size, square, fix_aspect_ratio=fix_aspect_ratio,
                                  zero_tangent_dist=zero_tangent, n_radial=radial,
                                  subpix_window_px=subpix_window, progress=bar)
    finally:
        bar.close()

    cam = result.camera
    cam.to_yaml(make_output_file_folder(out))
    plot_per_view_errors(result, make_output_file_folder(plot_path))

    pv = cam.per_view_rms_px
    lines = [
        f"{out}: {result.n_views} views used, {len(cam.skipped_views)} skipped "
        f"(board {board_size[0]}x{board_size[1]} inner corners, {square:g} mm squares, "
        f"image {cam.image_shape[1]}x{cam.image_shape[0]} px)",
        f"RMS reprojection error {cam.rms_px:.4f} px (per view {pv.min():.4f} .. {pv.max():.4f} px)",
    ]
    for name in ("fx", "fy", "cx", "cy"):
        lines.append(f"{name} = {getattr(cam, name):10.3f} +/- {cam.std(name):.3f} px")
    lines.append("distortion (k1 k2 p1 p2 k3 ...) = " + " ".join(f"{d:.6g}" for d in cam.dist_coeffs))
    if cam.skipped_views:
        lines.append("skipped (board not found): " + ", ".join(cam.skipped_views))
    lines.append(f"per-view error chart: {plot_path}")
    click.echo("\n".join(lines))
