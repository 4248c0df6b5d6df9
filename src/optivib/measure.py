"""The main job: video -> tracked markers -> displacement in mm -> output folder.

:func:`measure_video` is the one library call behind ``optivib track`` and
``optivib demo``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ._errors import OptivibError

__all__ = ["MeasureResult", "make_tracker", "measure_video"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MeasureResult:
    """What :func:`measure_video` produced."""

    tracks: list                # optivib.track.Tracks, one per target
    displacement: list          # optivib.geometry.Displacement or None, one per target
    outdir: Path
    files: dict
    run_info: dict


def measure_video(source, outdir, *, target_type: str = "checkerboard", board_size: tuple[int, int] | None = None,
                  square_size_mm: float | None = None, roi=None, target_name: str | Sequence[str] = "marker",
                  circle_options: dict | None = None, feature_options: dict | None = None,
                  references: Sequence[str] = (),
                  fps_hz: float | None = None, start: int = 0, stop: int | None = None, camera_path=None,
                  mm_per_px: float | None = None, distance_m: float | None = None,
                  arcsec_per_px: float | None = None, extrinsics_path=None,
                  station_path=None, station_options: dict | None = None,
                  tracker_options: dict | None = None,
                  progress: Callable[[int, int | None], None] | None = None) -> MeasureResult:
    """Track markers in a video and write ``points.csv``, ``targets.csv`` and ``run.json``.

    Parameters
    ----------
    source : str, path, list of paths, or a VideoSource-like object
        Anything :func:`optivib.io.open_video` accepts, or an already opened
        iterable of frames (e.g. :meth:`optivib.synth.Scene.frames` wrapped).
    outdir : path
        Output folder (created).  Every file is written atomically; ``run.json``
        is written last and says whether the input was complete.
    target_type : {"checkerboard", "circle", "features", "points"}
        Kind of marker; ``features``: natural texture, no marker (Shi-Tomasi points grouped by
        their motion into targets ``g1, g2, ...`` and ``static``, or one target per ROI);
        ``points``: the points ``feature_options["points_xy"]``, one target each
        (:func:`optivib.track.track_features`).
    board_size : (int, int)
        Checkerboard: inner corners ``(cols, rows)``.
    square_size_mm : float, optional
        Checkerboard: side of one marker square, mm; with ``camera_path`` gives PnP mode.
    roi : (x, y, w, h) or, for circles, a list of them
        Where to find the marker(s) in the first frame; circles: one target per ROI.
    target_name : str or list of str
        Target name(s) in the outputs (circles: one per target, default ``c1, c2, ...``).
    circle_options : dict, optional
        Passed to :func:`optivib.track.track_circles` (threshold, dark, sizes, ...).
    feature_options : dict, optional
        Passed to :func:`optivib.track.track_features` (``points_xy``, ``max_points``,
        ``quality_level``, ``min_distance_px``, ``window_px``, ``group``, ...).
    references : sequence of str
        Static reference targets: every other target's displacement is made
        relative to them (:func:`optivib.geometry.relative_to_references`).
    camera_path, mm_per_px, (distance_m, arcsec_per_px)
        Pixel -> mm mode (at most one).
    extrinsics_path : path, optional
        ``frame.yaml`` (camera -> world) for world-frame columns.
    station_path : path, optional
        Total-station log (``optivib station record``): its EDM distance
        replaces ``distance_m`` when that is not given, and frames where the
        instrument turned or tilted beyond the thresholds are invalid
        (``instrument_moved``).  ``station_options``: ``time_offset_s``,
        ``turn_threshold_arcsec``, ``tilt_threshold_arcsec``.
    tracker_options : dict, optional
        Passed to :func:`optivib.track.track_checkerboard`.
    progress : callable, optional
        ``progress(frames_done, frames_total_or_None)``.

    Returns
    -------
    MeasureResult
        ``tracks`` and ``displacement`` are lists (one entry per target).
    """
    from .calib import CameraModel
    from .geometry import Extrinsics, relative_to_references, to_physical
    from .io import decoder_threads_beside_tracking, ensure_output_dir, open_video
    from .io._video import is_lossy
    from .io._tables import versions, write_points_csv, write_run_json, write_targets_csv
    from .track import run_trackers

    t0 = time.perf_counter()
    if target_type not in ("checkerboard", "circle", "features", "points"):
        raise OptivibError(f"--target {target_type!r}: expected checkerboard, circle, features or points")
    if target_type == "points" and (feature_options or {}).get("points_xy") is None:
        raise OptivibError("--target points needs --at X,Y[;X,Y...] (px)")
    if target_type == "checkerboard" and board_size is None:
        raise OptivibError("--target checkerboard needs --board COLSxROWS (inner corners)")
    if target_type != "checkerboard" and camera_path is not None:
        kind = "circles" if target_type == "circle" else f"--target {target_type}"
        raise OptivibError(f"--camera (marker pose by PnP) needs a checkerboard target; for {kind} use "
                           f"--scale or --distance/--angular-resolution")
    outdir = ensure_output_dir(outdir)
    # read the small inputs first, so a bad file fails before the long work
    camera = CameraModel.from_yaml(camera_path) if camera_path is not None else None
    extrinsics = Extrinsics.from_yaml(extrinsics_path) if extrinsics_path is not None else None
    station = None
    if station_path is not None:
        from .totalstation import load_station_log

        station = load_station_log(station_path)
        if distance_m is None and mm_per_px is None and camera is None:
            if arcsec_per_px is None:
                raise OptivibError("--station gives the distance; it needs --angular-resolution ARCSEC_PER_PX "
                                   "to convert pixels to lengths")
            distance_m = station.distance_m
    if camera is not None and (square_size_mm is None):
        raise OptivibError("--camera needs --square MM (side of one marker square)")
    video = source
    if isinstance(source, (str, Path, list, tuple)):
        # decoded in its own thread, on the cores the tracker leaves free
        video = open_video(source, fps_hz=fps_hz, start=start, stop=stop, prefetch=4,
                           decoder_threads=decoder_threads_beside_tracking())
    name = str(getattr(video, "path", source))
    if camera is not None and hasattr(video, "image_shape") and tuple(video.image_shape) != tuple(camera.image_shape):
        raise OptivibError(f"{camera_path}: camera calibrated for {camera.image_shape[1]}x{camera.image_shape[0]} "
                           f"images, video is {video.image_shape[1]}x{video.image_shape[0]}")
    lossy = is_lossy(getattr(video, "codec", ""), getattr(video, "codec_profile", ""))
    if lossy:
        log.warning("%s: %s video is lossy; the reported sigma covers image noise only, not the "
                    "compression error (typically 0.01-0.03 px at camera quality)", name, video.codec)
    tracker = make_tracker(target_type, board_size=board_size, roi=roi, target_name=target_name,
                           circle_options=circle_options, feature_options=feature_options,
                           tracker_options=tracker_options, source_name=name)
    tracks_list = run_trackers(video, [tracker], source_name=name, progress=progress)[0]
    stability = None
    if station is not None:
        tracks_list, stability = _apply_station(tracks_list, station, station_options or {})
    if references:
        tracks_list = relative_to_references(tracks_list, references)
    disps = [to_physical(tr, mm_per_px=mm_per_px, distance_m=distance_m, arcsec_per_px=arcsec_per_px,
                         camera=camera, square_size_mm=square_size_mm, extrinsics=extrinsics)
             for tr in tracks_list]
    have_mm = any(d is not None for d in disps)
    files = {"points": outdir / "points.csv", "targets": outdir / "targets.csv", "run": outdir / "run.json"}
    write_points_csv(files["points"], tracks_list, disps if have_mm else None)
    write_targets_csv(files["targets"], tracks_list, disps if have_mm else None)
    elapsed = time.perf_counter() - t0
    first = tracks_list[0]
    if first.truncated:
        log.warning("%s", first.truncation_message or f"{name}: the video ended early")
    measured = [(t, d) for t, d in zip(tracks_list, disps) if t.target not in set(references)] or \
        list(zip(tracks_list, disps))
    valid_sig = [t.target_sigma_px[t.target_valid] for t, _ in measured]
    valid_sig = np.concatenate(valid_sig) if valid_sig else np.array([])
    valid_mm = [d.target_sigma_mm[d.target_valid] for _, d in measured if d is not None]
    valid_mm = np.concatenate(valid_mm) if valid_mm else np.array([])
    info = {
        "complete": not first.truncated,
        "input": {
            "source": name,
            "kind": getattr(video, "kind", "frames"),
            "fps_hz": getattr(video, "fps_hz", None),
            "fps_source": getattr(video, "fps_source", None),
            "image_shape": list(getattr(video, "image_shape", ()) or ()),
            "codec": getattr(video, "codec", ""),
            "codec_profile": getattr(video, "codec_profile", ""),
            "lossy": lossy,
            "start": start, "stop": stop,
            "truncated": bool(first.truncated),
            "truncation_message": first.truncation_message,
            "skipped_frames": [{"frame": int(i), "reason": r} for i, r in getattr(video, "skipped_frames", [])],
        },
        "frames": {"tracked": first.n_frames,
                   "target_valid": {t.target: int(t.target_valid.sum()) for t in tracks_list},
                   "first": int(first.frame[0]) if first.n_frames else None,
                   "last": int(first.frame[-1]) if first.n_frames else None},
        "targets": [_target_info(t, target_type, board_size, square_size_mm, references) for t in tracks_list],
        "references": list(references),
        "tracker": first.settings,
        "geometry": None if not have_mm else {
            "mode": next(d for d in disps if d is not None).mode,
            **next(d for d in disps if d is not None).settings,
            "distance_source": ("station" if station is not None and distance_m is not None
                                and distance_m == station.distance_m else None),
            "camera": None if camera_path is None else str(camera_path),
            "extrinsics": None if extrinsics_path is None else str(extrinsics_path)},
        "station": stability,
        "summary": {
            "median_sigma_px": float(np.nanmedian(valid_sig)) if valid_sig.size else None,
            "median_sigma_mm": float(np.nanmedian(valid_mm)) if valid_mm.size else None,
        },
        "timing": {"elapsed_s": elapsed, "frames_per_s": first.n_frames / elapsed if elapsed > 0 else None},
        "versions": versions(),
        "files": {k: v.name for k, v in files.items()},
    }
    write_run_json(files["run"], info)
    return MeasureResult(tracks=tracks_list, displacement=disps, outdir=outdir, files=files, run_info=info)


def _target_info(t, target_type, board_size, square_size_mm, references) -> dict:
    d = {"name": t.target, "type": target_type, "ref_xy_px": t.target_ref_xy_px,
         "role": "reference" if t.target in set(references) else "measured",
         "compensated_by": t.settings.get("compensated_by")}
    if target_type == "checkerboard":
        d.update(board_size=list(board_size), square_size_mm=square_size_mm, square_px=t.square_px)
    elif target_type in ("features", "points"):
        d.update(n_points=t.n_points, points_ref_xy_px=t.point_ref_xy_px)
    else:
        ok = t.target_valid
        d.update(semi_axes_px=(np.nanmedian(t.ellipse_px[ok, 2:4], axis=0) if ok.any() else None),
                 diameter_px=(float(np.nanmedian(t.ellipse_px[ok, 2] + t.ellipse_px[ok, 3])) if ok.any() else None))
    return d


def _apply_station(tracks_list, station, options: dict):
    """Invalidate frames where the instrument turned or tilted; return the tracks and a run.json record."""
    import dataclasses

    from .track import Reason

    first = tracks_list[0]
    st = station.stability(first.t_s, **options)
    moved = st.turned | st.tilted
    out = []
    for t in tracks_list:
        bad = moved & t.target_valid
        reason = np.where(bad, int(Reason.INSTRUMENT_MOVED), t.target_reason).astype(np.int8)
        pbad = moved[:, None] & t.point_valid
        out.append(dataclasses.replace(
            t, target_valid=t.target_valid & ~moved, target_reason=reason,
            target_dxy_px=np.where(bad[:, None], np.nan, t.target_dxy_px),
            target_cov_px2=np.where(bad[:, None, None], np.nan, t.target_cov_px2),
            point_valid=t.point_valid & ~moved[:, None],
            point_reason=np.where(pbad, int(Reason.INSTRUMENT_MOVED), t.point_reason).astype(np.int8),
            point_dxy_px=np.where(pbad[..., None], np.nan, t.point_dxy_px),
            point_sigma_px=np.where(pbad, np.nan, t.point_sigma_px)))
    if (~st.covered).any():
        log.warning("%s: %d of %d frames lie outside the station log's time span", station.path,
                    int((~st.covered).sum()), st.covered.size)
    record = {"log": str(station.path), "distance_m": station.distance_m, "sigma_distance_m": station.sigma_distance_m,
              "frames_turned": int(st.turned.sum()), "frames_tilted": int(st.tilted.sum()),
              "frames_outside_log": int((~st.covered).sum()), **{k: v for k, v in options.items()}}
    return out, record


def make_tracker(target_type: str, *, board_size: tuple[int, int] | None = None, roi=None,
                 target_name: str | Sequence[str] = "marker", circle_options: dict | None = None,
                 feature_options: dict | None = None, tracker_options: dict | None = None,
                 source_name: str = "video"):
    """The :class:`~optivib.track.FrameTracker` that :func:`measure_video` runs for these options.

    The same options as :func:`measure_video`'s; a tracker takes frames one at a time
    (:func:`optivib.track.run_trackers` over a file, or a live source frame by frame).

    Raises
    ------
    OptivibError
        Unknown ``target_type``, or options that do not fit it.
    """
    from .track import CheckerboardTracker, CircleTracker, FeatureTracker

    if target_type not in ("checkerboard", "circle", "features", "points"):
        raise OptivibError(f"--target {target_type!r}: expected checkerboard, circle, features or points")
    if target_type == "checkerboard":
        nm = target_name if isinstance(target_name, str) else (list(target_name) or ["marker"])[0]
        return CheckerboardTracker(board_size, roi=roi, name=nm, source_name=source_name, **(tracker_options or {}))
    elif target_type in ("features", "points"):
        rois = None if roi is None else ([roi] if np.ndim(roi) == 1 else list(roi))
        opts = dict(feature_options or {})
        if target_type == "points":
            rois = None
        else:
            opts.pop("points_xy", None)
        opts.setdefault("group", target_type == "features" and rois is None)
        names = None
        if target_name is not None and not (isinstance(target_name, str) and target_name == "marker"):
            names = [target_name] if isinstance(target_name, str) else (list(target_name) or None)
        if names is not None and opts["group"]:
            raise OptivibError("--name: grouped features are named g1, g2, ..., static (give --roi or "
                               "--no-group to name targets)")
        return FeatureTracker(rois=rois, names=names, source_name=source_name, **opts)
    else:
        rois = None if roi is None else ([roi] if np.ndim(roi) == 1 else list(roi))
        names = None
        if target_name is not None and not (isinstance(target_name, str) and target_name == "marker"):
            names = [target_name] if isinstance(target_name, str) else list(target_name)
            names = names or None
        return CircleTracker(rois=rois, names=names, source_name=source_name, **(circle_options or {}))
