"""``optivib track``: a thin wrapper over :func:`optivib.measure.measure_video`."""

from __future__ import annotations

import click

from .._errors import OptivibError


def _parse_roi(text: str | None):
    if text is None:
        return None
    try:
        x, y, w, h = (float(v) for v in text.split(","))
    except ValueError:
        raise OptivibError(f"--roi {text!r}: expected X,Y,W,H in px, e.g. 100,80,300,200") from None
    if w <= 0 or h <= 0:
        raise OptivibError(f"--roi {text!r}: width and height must be positive")
    return (x, y, w, h)


def _parse_angular_resolution(text: str | None) -> float | None:
    """A number of arcsec/px, or the combined ``arcsec_per_px`` of an ``optivib calibrate-angular`` YAML."""
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        pass
    from pathlib import Path

    import yaml

    path = Path(text)
    if not path.is_file():
        raise OptivibError(f"--angular-resolution {text!r}: expected arcsec per pixel or an angular.yaml file")
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise OptivibError(f"{path}: cannot read the angular calibration ({str(exc).splitlines()[0]})") from None
    if not isinstance(doc, dict) or "arcsec_per_px" not in doc:
        raise OptivibError(f"{path}: no arcsec_per_px key (expected the output of optivib calibrate-angular)")
    value = doc["arcsec_per_px"]
    if value is None:
        raise OptivibError(f"{path}: the horizontal and vertical resolutions differ significantly, so there is no "
                           f"combined arcsec_per_px; give one of arcsec_per_px_hz "
                           f"({doc.get('arcsec_per_px_hz')}) / arcsec_per_px_v ({doc.get('arcsec_per_px_v')}) "
                           f"as a number")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise OptivibError(f"{path}: arcsec_per_px {value!r} is not a number") from None


def _parse_points(texts) -> list | None:
    """``--at X,Y[;X,Y...]`` (repeatable) -> list of (x, y), px."""
    pts = []
    for text in texts:
        for item in text.replace(" ", "").split(";"):
            if not item:
                continue
            try:
                x, y = (float(v) for v in item.split(","))
            except ValueError:
                raise OptivibError(f"--at {text!r}: expected X,Y[;X,Y...] in px, e.g. 120.5,80;300,95") from None
            pts.append((x, y))
    return pts or None


def _parse_threshold(text: str):
    if text in ("otsu", "adaptive"):
        return text
    try:
        return float(text)
    except ValueError:
        raise OptivibError(f"--threshold {text!r}: expected otsu, adaptive or a grey level") from None


@click.command("track")
@click.argument("video", nargs=-1, required=True)
@click.option("--target", "target_type", type=click.Choice(["checkerboard", "circle", "features", "points"]),
              default="checkerboard", show_default=True,
              help="Kind of marker; features: natural texture, no marker (grouped by motion into g1, g2, ..., "
                   "static; or one target per --roi); points: the --at points, one target each.")
@click.option("--at", "at_points", multiple=True, metavar="X,Y[;X,Y...]",
              help="Points: positions to track in the first frame, px (repeatable).")
@click.option("--max-points", type=int, default=50, show_default=True, metavar="N",
              help="Features: most Shi-Tomasi points per --roi (or in the frame).")
@click.option("--quality-level", type=float, default=0.01, show_default=True,
              help="Features: Shi-Tomasi quality level (fraction of the best corner response).")
@click.option("--min-distance", "min_distance_px", type=float, default=10.0, show_default=True, metavar="PX",
              help="Features: smallest distance between two points.")
@click.option("--window", "window_px", type=int, default=21, show_default=True, metavar="PX",
              help="Features/points: side of each point's registration window (odd).")
@click.option("--residual-gate", type=float, default=1.5, show_default=True, metavar="RATIO",
              help="Features/points: reference update (large motion, turning or deforming texture) when a point's "
                   "residual exceeds RATIO times that against its last valid frame; 0: never (strictly drift-free).")
@click.option("--group/--no-group", "group", default=None,
              help="Features/points: group points by their motion [default: for --target features without --roi].")
@click.option("--board", metavar="COLSxROWS", help="Checkerboard: inner corners, e.g. 3x3.")
@click.option("--square", "square_mm", type=float, metavar="MM", help="Checkerboard: side of one square, mm.")
@click.option("--roi", "rois", multiple=True, metavar="X,Y,W,H",
              help="Search the marker only here in the first frame, px; circles: one target per --roi (repeatable).")
@click.option("--name", "names", multiple=True, metavar="NAME",
              help="Target name in the outputs (circles: one per target, repeatable, in --roi order or else in "
                   "reading order of the first frame: rows top to bottom, left to right) [default: marker; c1, c2, ...].")
@click.option("--circles", "n_circles", type=int, metavar="N", help="Circles: number of targets expected in the first frame.")
@click.option("--threshold", default="otsu", show_default=True, metavar="otsu|adaptive|LEVEL",
              help="Circles: binarisation before border following.")
@click.option("--polarity", type=click.Choice(["dark", "bright"]), default="dark", show_default=True,
              help="Circles: dark targets on a light background, or bright on dark.")
@click.option("--min-diameter", "min_diameter_px", type=float, default=6.0, show_default=True, metavar="PX",
              help="Circles: smallest target diameter.")
@click.option("--max-diameter", "max_diameter_px", type=float, metavar="PX", help="Circles: largest target diameter.")
@click.option("--min-axis-ratio", type=float, default=0.2, show_default=True, metavar="B/A",
              help="Circles: regions with a flatter direct-fit ellipse are not targets.")
@click.option("--edges", type=click.Choice(["subpixel", "pixel"]), default="subpixel", show_default=True,
              help="Circles: adjust sub-pixel edge points, or the border pixels (as in the paper).")
@click.option("--max-center-sigma", "max_center_sigma_px", type=float, default=0.1, show_default=True, metavar="PX",
              help="Circles: quality gate; a centre less certain than this is invalid.")
@click.option("--search", "search_px", type=float, metavar="PX",
              help="Circles: search radius around the predicted position [default: radius/2 + 4 px].")
@click.option("--reference", "references", multiple=True, metavar="NAME",
              help="Static reference target: displacements of the others are relative to it (repeatable).")
@click.option("--fps", "fps_hz", type=float, metavar="HZ", help="Override the frame rate (time base), Hz.")
@click.option("--start", type=int, default=0, show_default=True, metavar="FRAME", help="First frame to use.")
@click.option("--stop", type=int, metavar="FRAME", help="Stop before this frame.")
@click.option("--camera", "camera_path", type=click.Path(), metavar="CAMERA.YAML",
              help="Calibrated camera (from optivib calibrate): marker pose by PnP every frame.")
@click.option("--scale", "mm_per_px", type=float, metavar="MM_PER_PX", help="Fixed object-space scale.")
@click.option("--distance", "distance_m", type=float, metavar="M", help="Distance to the target (with --angular-resolution).")
@click.option("--angular-resolution", "arcsec_per_px", metavar="ARCSEC_PER_PX|ANGULAR.YAML",
              help="Angular size of one pixel (image-assisted total station), or the angular.yaml of optivib "
                   "calibrate-angular: b = d tan(beta).")
@click.option("--station", "station_path", type=click.Path(), metavar="STATION.CSV",
              help="Total-station log (optivib station record): EDM distance, and frames where the instrument "
                   "turned or tilted are invalid.")
@click.option("--station-offset", "station_offset_s", type=float, default=0.0, show_default=True, metavar="S",
              help="Time in the station log at which the video's t = 0.")
@click.option("--turn-threshold", "turn_threshold_arcsec", type=float, metavar="ARCSEC",
              help="Stability control: largest Hz/V change accepted [default: the log reader's].")
@click.option("--tilt-threshold", "tilt_threshold_arcsec", type=float, metavar="ARCSEC",
              help="Stability control: largest compensator tilt change accepted [default: the log reader's].")
@click.option("--extrinsics", "extrinsics_path", type=click.Path(), metavar="FRAME.YAML",
              help="Camera -> world/machine frame; adds world-frame columns.")
@click.option("--template-frames", type=int, default=30, show_default=True,
              help="Checkerboard: frames averaged into the reference template.")
@click.option("--fb-threshold", type=float, default=0.5, show_default=True, metavar="PX",
              help="Checkerboard, features, points: forward-backward error limit of the coarse track.")
@click.option("--prefilter", default="auto", show_default=True, metavar="PX|auto",
              help="Checkerboard: anti-aliasing Gaussian before the fine registration, px.")
@click.option("-o", "--output", "outdir", required=True, type=click.Path(), metavar="OUTDIR",
              help="Output folder for points.csv, targets.csv, run.json.")
@click.pass_context
def track(ctx, video, target_type, at_points, max_points, quality_level, min_distance_px, window_px, residual_gate,
          group, board, square_mm, rois, names, n_circles, threshold, polarity, min_diameter_px,
          max_diameter_px, min_axis_ratio, edges, max_center_sigma_px, search_px, references, fps_hz, start, stop,
          camera_path, mm_per_px, distance_m, arcsec_per_px, station_path, station_offset_s, turn_threshold_arcsec,
          tilt_threshold_arcsec, extrinsics_path, template_frames, fb_threshold, prefilter, outdir):
    """Track markers in VIDEO (a video file, image folder, glob pattern, image files or .npy stack).

    \b
    Examples:
      optivib track boom.mp4 --board 3x3 --scale 0.5 -o run
      optivib track bridge.mp4 --target circle --name tip --name ground --reference ground \\
          --angular-resolution 1.963 --distance 31.4 -o run
      optivib track frame.mp4 --target features --reference static --scale 0.2 -o run
      optivib track frame.mp4 --target points --at "120,80;300,95" -o run
    """
    from ..detect import parse_board
    from ..measure import measure_video
    from ._progress import progress_for

    from .._errors import positive_float

    roi_list = [_parse_roi(r) for r in rois]
    arcsec_per_px = _parse_angular_resolution(arcsec_per_px)
    circle_options = None
    tracker_options = None
    feature_options = None
    points = _parse_points(at_points)
    if points is not None and target_type != "points":
        raise OptivibError("--at gives points for --target points")
    if target_type in ("features", "points"):
        if board is not None or square_mm is not None:
            raise OptivibError(f"--board/--square describe a checkerboard; not used with --target {target_type}")
        if target_type == "points" and points is None:
            raise OptivibError("--target points needs --at X,Y[;X,Y...] (px)")
        if target_type == "points" and roi_list:
            raise OptivibError("--roi: --target points tracks the --at points; use --target features with --roi")
        if not residual_gate >= 0:
            raise OptivibError(f"--residual-gate {residual_gate:g}: expected a ratio > 1, or 0 (no reference update)")
        board_size = None
        feature_options = dict(points_xy=points, max_points=max_points, quality_level=quality_level,
                               min_distance_px=min_distance_px, window_px=window_px, fb_threshold_px=fb_threshold,
                               residual_gate=residual_gate)
        if group is not None:
            feature_options["group"] = group
        roi = roi_list or None
        target_name = list(names) if names else None
    elif target_type == "checkerboard":
        if board is None:
            raise OptivibError("--board COLSxROWS is required for --target checkerboard (inner corners, e.g. 3x3)")
        board_size = parse_board(board)
        if len(roi_list) > 1:
            raise OptivibError("--roi: a checkerboard takes one --roi")
        if len(names) > 1:
            raise OptivibError("--name: a checkerboard takes one --name")
        if references:
            raise OptivibError("--reference needs several targets (--target circle)")
        if prefilter != "auto":
            try:
                prefilter = float(prefilter)
            except ValueError:
                raise OptivibError(f"--prefilter {prefilter!r}: expected a sigma in px or 'auto'") from None
        tracker_options = dict(n_template_frames=template_frames, fb_threshold_px=fb_threshold,
                               prefilter_sigma_px=prefilter)
        roi = roi_list[0] if roi_list else None
        target_name = names[0] if names else "marker"
    else:
        if board is not None or square_mm is not None:
            raise OptivibError("--board/--square describe a checkerboard; not used with --target circle")
        board_size = None
        positive_float(min_diameter_px, "--min-diameter", "a diameter in px")
        if max_diameter_px is not None:
            positive_float(max_diameter_px, "--max-diameter", "a diameter in px")
            if max_diameter_px < min_diameter_px:
                raise OptivibError(f"--max-diameter {max_diameter_px:g} is below --min-diameter {min_diameter_px:g}")
        positive_float(max_center_sigma_px, "--max-center-sigma", "a standard deviation in px")
        if search_px is not None:
            positive_float(search_px, "--search", "a radius in px")
        if not 0 <= min_axis_ratio < 1:
            raise OptivibError(f"--min-axis-ratio {min_axis_ratio:g}: expected a ratio in [0, 1)")
        if n_circles is not None and n_circles < 1:
            raise OptivibError(f"--circles {n_circles}: expected at least 1")
        if roi_list and n_circles is not None and n_circles != len(roi_list):
            raise OptivibError(f"--circles {n_circles} but {len(roi_list)} --roi given")
        circle_options = dict(threshold=_parse_threshold(threshold), dark=polarity == "dark",
                              min_diameter_px=min_diameter_px, max_diameter_px=max_diameter_px,
                              min_axis_ratio=min_axis_ratio, subpixel=edges == "subpixel",
                              max_center_sigma_px=max_center_sigma_px, search_px=search_px, n_targets=n_circles)
        roi = roi_list or None
        target_name = list(names) if names else None
    station_options = None
    if station_path is not None:
        station_options = {"time_offset_s": station_offset_s}
        if turn_threshold_arcsec is not None:
            station_options["turn_threshold_arcsec"] = positive_float(turn_threshold_arcsec, "--turn-threshold",
                                                                      "an angle in arcsec")
        if tilt_threshold_arcsec is not None:
            station_options["tilt_threshold_arcsec"] = positive_float(tilt_threshold_arcsec, "--tilt-threshold",
                                                                      "an angle in arcsec")
    elif turn_threshold_arcsec is not None or tilt_threshold_arcsec is not None or station_offset_s:
        raise OptivibError("--station-offset/--turn-threshold/--tilt-threshold need --station STATION.CSV")
    source = list(video) if len(video) > 1 else video[0]
    bar = progress_for(ctx.obj, "frames")
    try:
        res = measure_video(source, outdir, target_type=target_type, board_size=board_size, square_size_mm=square_mm,
                            roi=roi, target_name=target_name, circle_options=circle_options,
                            feature_options=feature_options,
                            references=list(references), fps_hz=fps_hz, start=start, stop=stop,
                            camera_path=camera_path, mm_per_px=mm_per_px, distance_m=distance_m,
                            arcsec_per_px=arcsec_per_px, extrinsics_path=extrinsics_path,
                            station_path=station_path, station_options=station_options,
                            tracker_options=tracker_options, progress=bar)
    finally:
        bar.close()
    tr = res.tracks[0]
    quiet = (ctx.obj or {}).get("quiet", 0)
    if not quiet:
        s = res.run_info["summary"]
        sig = s["median_sigma_px"]
        valid = ", ".join(f"{t.target} {int(t.target_valid.sum())}" for t in res.tracks)
        click.echo(f"{tr.n_frames} frames; valid: {valid}; "
                   + (f"median sigma {sig:.2g} px" if sig is not None else "no valid sample")
                   + (f" = {s['median_sigma_mm']:.3g} mm" if s.get("median_sigma_mm") else "")
                   + f"; {res.run_info['timing']['frames_per_s']:.1f} frames/s")
        click.echo(f"wrote {res.files['points']}, {res.files['targets']}, {res.files['run']}")
    if tr.truncated:
        # the outputs are kept (they hold every frame that could be read) but marked incomplete,
        # and the exit status says so: a script must not take them for the whole recording
        click.echo(f"optivib track: warning: {tr.truncation_message or 'the video ended early'}; "
                   f"outputs hold the {tr.n_frames} frames read (run.json: complete=false)", err=True)
        ctx.exit(2)
