"""Tracks in px -> displacement in mm (and world frame), choosing the mode from what the user gave."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._errors import OptivibError
from ._frames import Extrinsics, displacement_to_world, image_displacement_to_world
from ._pnp import estimate_marker_poses, marker_displacement
from ._scale import angular_to_mm, scale_to_mm

__all__ = ["Displacement", "to_physical"]


@dataclass(frozen=True)
class Displacement:
    """Physical displacement of a tracked target and its points.

    Attributes
    ----------
    mode : {"scale", "angular", "pnp"}
        How px became mm: fixed scale, angular resolution and distance, or
        marker pose from a calibrated camera.
    target_dxy_mm : (n_frames, 2) ndarray
        In-plane displacement of the target centre, mm: image x/y axes
        (scale, angular) or the reference marker's x/y axes (pnp).
    target_sigma_mm : (n_frames,) ndarray
        Standard deviation per coordinate, ``sqrt((sx^2 + sy^2) / 2)``, mm.
    target_valid : (n_frames,) bool ndarray
    point_dxy_mm, point_sigma_mm : (n_frames, n_points, 2), (n_frames, n_points)
        The same for each point.
    dxyz_cam_mm, sigma_dxyz_cam_mm : (n_frames, 3) ndarrays or None
        Displacement of the target centre in the camera frame (pnp only).
    xyz_world_mm, sigma_xyz_world_mm : (n_frames, 3) ndarrays or None
        Position of the target centre in the world frame (pnp + extrinsics).
    dxyz_world_mm, sigma_dxyz_world_mm : (n_frames, 3) ndarrays or None
        Displacement of the target centre in world axes (any mode + extrinsics).
    world_frame : str or None
    settings : dict
    """

    mode: str
    target_dxy_mm: np.ndarray
    target_sigma_mm: np.ndarray
    target_valid: np.ndarray
    point_dxy_mm: np.ndarray
    point_sigma_mm: np.ndarray
    dxyz_cam_mm: np.ndarray | None = None
    sigma_dxyz_cam_mm: np.ndarray | None = None
    xyz_world_mm: np.ndarray | None = None
    sigma_xyz_world_mm: np.ndarray | None = None
    dxyz_world_mm: np.ndarray | None = None
    sigma_dxyz_world_mm: np.ndarray | None = None
    world_frame: str | None = None
    settings: dict = field(default_factory=dict)


def _iso(sig2: np.ndarray) -> np.ndarray:
    """Per-axis sigmas (..., 2) -> one sigma per coordinate."""
    return np.sqrt(np.mean(np.asarray(sig2) ** 2, axis=-1))


def _plane_points_mm(xy_px, camera, R_ref, t_ref_m):
    """Points (distorted px) back-projected onto the reference marker plane, marker coords in mm."""
    import cv2

    shp = xy_px.shape
    pts = xy_px.reshape(-1, 2)
    out = np.full((pts.shape[0], 2), np.nan)
    ok = np.all(np.isfinite(pts), axis=1)
    if ok.any():
        und = cv2.undistortPoints(pts[ok].reshape(-1, 1, 2).astype(np.float64), camera.camera_matrix,
                                  camera.dist_coeffs).reshape(-1, 2)
        rays = np.column_stack([und, np.ones(len(und))])  # camera frame directions
        n = R_ref[:, 2]  # marker z axis in the camera frame; plane n . (X - t) = 0
        lam = (n @ t_ref_m) / (rays @ n)
        X = rays * lam[:, None]
        m = (X - t_ref_m) @ R_ref  # marker coordinates (rows: R_ref^T (X - t))
        out[ok] = m[:, :2] * 1000.0
    return out.reshape(shp)


def to_physical(tracks, *, mm_per_px: float | None = None, distance_m: float | None = None,
                arcsec_per_px: float | None = None, camera=None, square_size_mm: float | None = None,
                extrinsics: Extrinsics | None = None) -> Displacement | None:
    """Convert :class:`optivib.track.Tracks` to millimetres, with sigma propagated.

    Exactly one mode must be given: ``mm_per_px``; ``distance_m`` with
    ``arcsec_per_px``; or ``camera`` with ``square_size_mm`` (PnP of the
    checkerboard every frame, distortion removed).  Returns None when none is
    given.  ``extrinsics`` (camera -> world) adds world-frame columns.

    In pnp mode the target centre (centroid of the inner corners) is the
    marker origin.  The datum is the pose solved from the reference corner
    positions (where the tracked displacement is zero).  The in-plane
    displacement (``target_dxy_mm``, and the points') is the back-projection
    of the tracked image position onto the datum's marker plane, with lens
    distortion removed; its sigma is the tracker sigma times the local scale
    (mm/px).  The 3-D displacement of the marker origin in the camera frame
    (``dxyz_cam_mm``) comes from the weighted PnP pose of every frame, with
    the covariance propagated from the corner sigmas; for a small marker its
    depth component is much less certain than the in-plane ones.  Sigmas are
    each frame's own uncertainty: the datum's error is a common offset of all
    frames, reported as ``settings["datum_sigma_mm"]``.
    """
    modes = [mm_per_px is not None, distance_m is not None or arcsec_per_px is not None, camera is not None]
    if sum(modes) > 1:
        raise OptivibError("give only one of --scale, --distance/--angular-resolution, --camera")
    if sum(modes) == 0:
        if extrinsics is not None:
            raise OptivibError("--extrinsics needs --scale, --distance/--angular-resolution or --camera")
        return None
    tdx = tracks.target_dxy_px
    tsig = tracks.target_sigma_px
    pdx = tracks.point_dxy_px
    psig = tracks.point_sigma_px
    valid = tracks.target_valid.copy()
    extra: dict = {}
    if mm_per_px is not None or modes[1]:
        if mm_per_px is not None:
            mode = "scale"
            conv = lambda d, s: scale_to_mm(d, s, mm_per_px)  # noqa: E731
            settings = dict(mm_per_px=float(mm_per_px))
        else:
            if distance_m is None or arcsec_per_px is None:
                raise OptivibError("--distance and --angular-resolution must be given together")
            mode = "angular"
            conv = lambda d, s: angular_to_mm(d, s, distance_m, arcsec_per_px)  # noqa: E731
            settings = dict(distance_m=float(distance_m), arcsec_per_px=float(arcsec_per_px))
        t_mm, t_s2 = conv(tdx, tsig)
        p_mm, p_s2 = conv(pdx.reshape(-1, 2), psig.reshape(-1))
        p_mm = p_mm.reshape(pdx.shape)
        p_sig = _iso(p_s2).reshape(psig.shape)
        t_sig = _iso(t_s2)
        if extrinsics is not None:
            d_w, cov_w = image_displacement_to_world(t_mm, t_s2, extrinsics)
            extra.update(dxyz_world_mm=d_w, sigma_dxyz_world_mm=np.sqrt(np.einsum("nii->ni", cov_w)))
    else:
        if getattr(tracks, "kind", "checkerboard") != "checkerboard" or tracks.board_size is None:
            raise OptivibError("--camera (marker pose by PnP) needs a checkerboard target")
        if square_size_mm is None or not np.isfinite(square_size_mm) or square_size_mm <= 0:
            raise OptivibError("--camera needs the marker's --square MM (side of one square)")
        from ..detect import checkerboard_object_points

        mode = "pnp"
        obj = checkerboard_object_points(tracks.board_size, square_size_mm / 1000.0)
        center = obj.mean(axis=0)
        obj_c = obj - center
        # The datum is the pose of the reference corner positions (where point_dxy_px = 0), so that
        # dx_mm = 0 <=> dx_px = 0 as in the other modes; it is solved as an extra first frame.
        xy = np.concatenate([tracks.point_ref_xy_px[None], tracks.point_xy_px])
        sig_ref = np.nanmedian(tracks.point_sigma_px) if np.isfinite(tracks.point_sigma_px).any() else 1.0
        sig = np.concatenate([np.full((1, tracks.n_points), sig_ref), tracks.point_sigma_px])
        ok = np.concatenate([np.ones((1, tracks.n_points), bool), tracks.point_valid])
        all_poses = estimate_marker_poses(xy, sig, ok, obj_c, camera)
        if not all_poses.valid[0]:
            raise OptivibError("--camera: the marker pose of the reference frame could not be solved "
                               "(check the camera file and --board/--square)")
        md = marker_displacement(all_poses, ref_index=0)
        poses = all_poses.select(slice(1, None))
        valid = valid & md.valid[1:]
        # sigma: the frame's own uncertainty; the datum's (a common offset of every frame) is left out,
        # as in the px modes, and reported in run.json as datum_sigma_mm
        own_cam = md.cov_cam_mm2[1:] - md.cov_ref_cam_mm2[1:]
        sig_cam = np.sqrt(np.clip(np.einsum("nii->ni", own_cam), 0, None))
        datum = np.sqrt(np.einsum("nii->ni", md.cov_ref_marker_mm2[1:])[:, :2])
        settings = dict(square_size_mm=float(square_size_mm), camera_fx_px=camera.fx,
                        datum="pose of the reference corner positions",
                        datum_sigma_mm=float(np.nanmedian(_iso(datum))) if valid.any() else None)
        R_ref, t_ref = all_poses.R_cam_marker[0], all_poses.t_cam_marker_m[0]
        # In-plane displacements (target and points): back-projection of the tracked image positions
        # onto the datum's marker plane.  Exact for motion in that plane, with distortion removed; it
        # uses the precise 2-D track directly instead of the per-frame pose, whose depth is far less
        # certain for a small marker and would leak into x/y through any tilt of the datum.
        if not np.all(np.isfinite(R_ref)):
            raise OptivibError("--camera: the reference marker pose is not finite")

        def plane(xy):
            return _plane_points_mm(xy, camera, R_ref, t_ref)

        def local_scale(xy0):  # mm per px at each reference position (mean of the x and y steps)
            X0 = plane(xy0)
            sx = np.linalg.norm(plane(xy0 + [1.0, 0.0]) - X0, axis=-1)
            sy = np.linalg.norm(plane(xy0 + [0.0, 1.0]) - X0, axis=-1)
            return 0.5 * (sx + sy)

        X0 = plane(tracks.point_ref_xy_px)
        p_mm = plane(tracks.point_xy_px) - X0[None]
        p_sig = psig * local_scale(tracks.point_ref_xy_px)[None]
        T0 = plane(tracks.target_ref_xy_px[None])[0]
        t_mm = np.where(valid[:, None], plane(tracks.target_xy_px) - T0[None], np.nan)
        t_sig = np.where(valid, tsig * local_scale(tracks.target_ref_xy_px[None])[0], np.nan)
        settings["in_plane"] = "back-projection onto the reference marker plane"
        extra.update(dxyz_cam_mm=np.where(valid[:, None], md.dxyz_cam_mm[1:], np.nan),
                     sigma_dxyz_cam_mm=np.where(valid[:, None], sig_cam, np.nan))
        if extrinsics is not None:
            from ._frames import to_world

            cov_t = poses.cov_pose[:, 3:, 3:]
            p_w, cov_w = to_world(poses.t_cam_marker_m, cov_t, extrinsics)
            d_w, cov_dw = displacement_to_world(md.dxyz_cam_mm[1:], own_cam, extrinsics)
            extra.update(xyz_world_mm=np.where(valid[:, None], p_w * 1000.0, np.nan),
                         sigma_xyz_world_mm=np.where(valid[:, None],
                                                     np.sqrt(np.einsum("nii->ni", cov_w)) * 1000.0, np.nan),
                         dxyz_world_mm=np.where(valid[:, None], d_w, np.nan),
                         sigma_dxyz_world_mm=np.where(valid[:, None], np.sqrt(np.einsum("nii->ni", cov_dw)), np.nan))
    if extrinsics is not None:
        settings["world_frame"] = extrinsics.world_frame
    t_mm = np.where(valid[:, None], t_mm, np.nan)
    return Displacement(mode=mode, target_dxy_mm=t_mm, target_sigma_mm=np.where(valid, t_sig, np.nan),
                        target_valid=valid, point_dxy_mm=np.where(tracks.point_valid[..., None], p_mm, np.nan),
                        point_sigma_mm=np.where(tracks.point_valid, p_sig, np.nan),
                        world_frame=None if extrinsics is None else extrinsics.world_frame,
                        settings=settings, **extra)
