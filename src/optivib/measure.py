"""The main job: video -> tracked markers -> displacement in mm -> output folder.

:func:`measure_video` is the one library call behind ``optivib track`` and
``optivib demo``.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from ._errors import OptivibError
from .config import MeasureConfig

__all__ = ["MeasureResult", "Scaling", "measure_video"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class MeasureResult:
    """What :func:`measure_video` produced."""

    tracks: list                # optivib.track.Tracks, one per target
    displacement: list          # optivib.geometry.Displacement or None, one per target
    outdir: Path
    files: dict
    run_info: dict


class Scaling:
    """Pixels -> mm (and the world frame) of a configuration, as ``optivib track`` converts them: the
    static reference targets removed, then :func:`optivib.geometry.to_physical` (camera and extrinsics
    read once, here).  ``distance_m`` may be set after construction (the total station's EDM distance)."""

    def __init__(self, config: MeasureConfig):
        from .calib import CameraModel
        from .geometry import Extrinsics

        sc = config.scale
        self.config = config
        self.camera = CameraModel.from_yaml(sc.camera) if sc.camera is not None else None
        self.extrinsics = Extrinsics.from_yaml(sc.extrinsics) if sc.extrinsics is not None else None
        self.distance_m = sc.distance_m

    def __call__(self, tracks_list) -> tuple[list, list]:
        """``(tracks relative to the references, displacements)``; a displacement is None without a scale."""
        from .geometry import relative_to_references, to_physical

        refs = list(self.config.target.references)
        if refs:
            tracks_list = relative_to_references(tracks_list, refs)
        sc = self.config.scale
        disps = [to_physical(tr, mm_per_px=sc.mm_per_px, distance_m=self.distance_m, arcsec_per_px=sc.arcsec_per_px,
                             camera=self.camera, square_size_mm=self.config.target.square_mm,
                             extrinsics=self.extrinsics) for tr in tracks_list]
        return tracks_list, disps


def measure_video(source, outdir, config: MeasureConfig | None = None, *,
                  progress: Callable[[int, int | None], None] | None = None, cluster=None) -> MeasureResult:
    """Track markers in a video and write ``points.csv``, ``targets.csv`` and ``run.json``.

    Parameters
    ----------
    source : str, path, list of paths, or a VideoSource-like object
        Anything :func:`optivib.io.open_video` accepts, or an already opened
        iterable of frames (e.g. :meth:`optivib.synth.Scene.frames` wrapped).
    outdir : path
        Output folder (created when the results are written: a run that fails creates nothing).
        Every file is written atomically; ``run.json`` is written last, says whether the input was
        complete and records the effective ``config`` (which ``optivib track --config run.json``
        takes back).
    config : MeasureConfig, optional
        What to track and how to scale it (:mod:`optivib.config`); default: a
        checkerboard, which needs ``target.board``.  Checked with
        :meth:`~optivib.config.MeasureConfig.validate` before anything is read.
    progress : callable, optional
        ``progress(frames_done, frames_total_or_None)``.
    cluster : distributed.Client, optional
        Track on this Dask cluster (:func:`optivib.scaleout.open_cluster`): the recording is cut into
        chunks tracked by its workers, with the serial run's results
        (:func:`optivib.scaleout.track_on_cluster`); ``run.json``'s ``parallel`` says how it ran, or
        why it ran serially.

    Returns
    -------
    MeasureResult
        ``tracks`` and ``displacement`` are lists (one entry per target).

    Examples
    --------
    >>> from optivib.config import MeasureConfig
    >>> cfg = MeasureConfig().updated({"target": {"board": "3x3"}, "scale": {"mm_per_px": 0.5}})
    >>> cfg.target.board, cfg.scale.mm_per_px
    ((3, 3), 0.5)
    """
    from .io import check_output_dir, ensure_output_dir
    from .io._tables import write_points_csv, write_run_json, write_targets_csv

    t0 = time.perf_counter()
    config = (MeasureConfig() if config is None else config).validate()
    sc = config.scale
    outdir = check_output_dir(outdir)  # created when the results are written: a failed run leaves nothing
    # read the small inputs first, so a bad file fails before the long work
    scaling = Scaling(config)
    camera = scaling.camera
    station = None
    if config.station.log is not None:
        from .totalstation import load_station_log

        station = load_station_log(config.station.log)
        if scaling.distance_m is None and sc.mm_per_px is None and camera is None:
            scaling.distance_m = station.distance_m
    video, name, lossy = _open_source(source, config, camera)
    tracker = config.tracker(source_name=name)
    tracks_list, parallel, skipped = _track(video, tracker, source, config, name, progress, cluster)
    stability = None
    if station is not None:
        tracks_list, stability = _apply_station(tracks_list, station, config.station_options())
    tracks_list, disps = scaling(tracks_list)
    have_mm = any(d is not None for d in disps)
    ensure_output_dir(outdir)
    files = {"points": outdir / "points.csv", "targets": outdir / "targets.csv", "run": outdir / "run.json"}
    write_points_csv(files["points"], tracks_list, disps if have_mm else None)
    write_targets_csv(files["targets"], tracks_list, disps if have_mm else None)
    elapsed = time.perf_counter() - t0
    first = tracks_list[0]
    if first.truncated:
        log.warning("%s", first.truncation_message or f"{name}: the video ended early")
    info = _run_record(config, video, name, lossy, skipped, tracks_list, disps, scaling, station, stability,
                       parallel, files, elapsed)
    write_run_json(files["run"], info)
    return MeasureResult(tracks=tracks_list, displacement=disps, outdir=outdir, files=files, run_info=info)


def _open_source(source, config: MeasureConfig, camera):
    """The frames of ``source`` (a file opened with the config's input options, or the given iterable), its
    name, and whether its codec is lossy (warned about); a calibrated camera must match its image size."""
    from .io import decoder_threads_beside_tracking, open_video
    from .io._video import is_lossy

    video = source
    if isinstance(source, (str, Path, list, tuple)):
        # decoded in its own thread, on the cores the tracker leaves free
        video = open_video(source, fps_hz=config.input.fps_hz, start=config.input.start, stop=config.input.stop,
                           prefetch=4, decoder_threads=decoder_threads_beside_tracking())
    name = str(getattr(video, "path", source))
    if camera is not None and hasattr(video, "image_shape") and tuple(video.image_shape) != tuple(camera.image_shape):
        raise OptivibError(f"{config.scale.camera}: camera calibrated for {camera.image_shape[1]}x"
                           f"{camera.image_shape[0]} images, video is {video.image_shape[1]}x{video.image_shape[0]}")
    lossy = is_lossy(getattr(video, "codec", ""), getattr(video, "codec_profile", ""))
    if lossy:
        log.warning("%s: %s video is lossy; the per-frame sigma covers image noise only, and the compression "
                    "error (typically 0.01-0.03 px at camera quality) enters it only where the record's scatter "
                    "about a smooth motion shows it (run.json: targets[].pixel_locking)", name, video.codec)
    return video, name, lossy


def _track(video, tracker, source, config: MeasureConfig, name: str, progress, cluster):
    """Run ``tracker`` over ``video``, serially or on a Dask ``cluster``: ``(tracks, parallel, skipped)``,
    ``parallel`` what ``run.json`` says of how it ran (None: serially, as asked), ``skipped`` the frames
    the reader skipped."""
    from .track import run_trackers

    correct_locking = config.target.pixel_locking is not False
    parallel = None
    skipped = None
    if cluster is not None and isinstance(source, (str, Path, list, tuple)):
        from .scaleout._chunks import track_on_cluster

        tracks_list, parallel, skipped, _, _ = track_on_cluster(
            cluster, video, tracker, source=source, video_options={"fps_hz": config.input.fps_hz},
            source_name=name, progress=progress, correct_locking=correct_locking)
    else:
        if cluster is not None:
            parallel = {"mode": "serial", "why": "the source is a stream of frames, not a file"}
        tracks_list = run_trackers(video, [tracker], source_name=name, progress=progress,
                                   correct_locking=correct_locking)[0]
    if skipped is None:
        skipped = list(getattr(video, "skipped_frames", []))
    return tracks_list, parallel, skipped


def _run_record(config: MeasureConfig, video, name, lossy, skipped, tracks_list, disps, scaling, station,
                stability, parallel, files, elapsed) -> dict:
    """The ``run.json`` record of a run of :func:`measure_video`."""
    from .io._tables import versions

    tgt, sc = config.target, config.scale
    references = list(tgt.references)
    first = tracks_list[0]
    have_mm = any(d is not None for d in disps)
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
            "start": config.input.start, "stop": config.input.stop,
            "truncated": bool(first.truncated),
            "truncation_message": first.truncation_message,
            "skipped_frames": [{"frame": int(i), "reason": r} for i, r in skipped],
        },
        "frames": {"tracked": first.n_frames,
                   "target_valid": {t.target: int(t.target_valid.sum()) for t in tracks_list},
                   "first": int(first.frame[0]) if first.n_frames else None,
                   "last": int(first.frame[-1]) if first.n_frames else None},
        "targets": [_target_info(t, tgt.type, tgt.board, tgt.square_mm, references) for t in tracks_list],
        "references": list(references),
        "tracker": first.settings,
        "geometry": None if not have_mm else {
            "mode": next(d for d in disps if d is not None).mode,
            **next(d for d in disps if d is not None).settings,
            "distance_source": ("station" if station is not None and scaling.distance_m is not None
                                and scaling.distance_m == station.distance_m else None),
            "camera": sc.camera,
            "extrinsics": sc.extrinsics},
        "station": stability,
        "summary": {
            "median_sigma_px": float(np.nanmedian(valid_sig)) if valid_sig.size else None,
            "median_sigma_mm": float(np.nanmedian(valid_mm)) if valid_mm.size else None,
        },
        "timing": {"elapsed_s": elapsed, "frames_per_s": first.n_frames / elapsed if elapsed > 0 else None},
        # how the frames were tracked: serially (the default), or in chunks on a Dask cluster, or why not
        "parallel": parallel or {"mode": "serial"},
        "config": config.to_dict(),
        "versions": versions(),
        "files": {k: v.name for k, v in files.items()},
    }
    return info


def _target_info(t, target_type, board_size, square_size_mm, references) -> dict:
    d = {"name": t.target, "type": target_type, "ref_xy_px": t.target_ref_xy_px,
         "role": "reference" if t.target in set(references) else "measured",
         "compensated_by": t.settings.get("compensated_by"),
         # how the record's pixel locking was measured, what was removed, the systematic sigma it added
         "pixel_locking": t.settings.get("pixel_locking"), "systematic_px": t.settings.get("systematic_px"),
         # checkerboard: the registration reported, with the anti-aliasing filter or without, and why
         "prefilter_choice": t.settings.get("prefilter_choice")}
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

    from ._reason import Reason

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
