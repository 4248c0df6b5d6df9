"""A synthetic 6-DOF TCP test: the rectangle laps of Mäkinen et al. seen by two noisy pose sources.

The TCP runs the paper's test trajectory (their Section IV): a rectangle in a
vertical plane facing a wall, three times, then closer to the wall, three
more laps, and back to the start, every segment a quintic (minimum-jerk)
path; the orientation follows the motion with a few degrees of tilt.  Two
pose sources see it, each in its own frame, with its own noise per degree of
freedom and its own dropouts:

* ``slam``: poses of the camera on the TCP in a SLAM map frame (a rigid
  transform of the world, optionally scaled as a monocular map);
* ``marker``: poses of a marker fixed to the TCP with a lever arm, in a
  motion-capture frame;

and the ``reference``: the true TCP with small encoder-like noise.
Orientation noise is a small rotation applied in the frame, per axis.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .._errors import OptivibError

__all__ = ["CraneFusionResult", "PoseScene", "crane_pose_scene", "rectangle_laps", "run_crane_fusion"]


def _quintic(u):
    u = np.clip(u, 0.0, 1.0)
    return 10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5


def rectangle_laps(t_s, *, width_m=1.2, height_m=0.8, wall_step_m=0.5, laps=3, segment_s=2.0,
                   start_m=(4.0, 0.0, 2.0)) -> np.ndarray:
    """TCP positions ``(n, 3)`` of the paper's test path at times ``t_s`` (world: x towards the wall, z up).

    Corner to corner in ``segment_s`` each (quintic), ``laps`` laps of the
    rectangle in the y-z plane, a move of ``wall_step_m`` towards the wall
    (+x), ``laps`` more laps, and back to the start.
    """
    x0, y0, z0 = start_m
    rect = [(0.0, 0.0), (width_m, 0.0), (width_m, height_m), (0.0, height_m)]
    pts = [(x0, y0, z0)]
    for depth in (0.0, wall_step_m):
        if depth:
            pts.append((x0 + depth, y0, z0))
        for _ in range(laps):
            for dy, dz in rect[1:] + rect[:1]:
                pts.append((x0 + depth, y0 + dy, z0 + dz))
    pts.append((x0, y0, z0))
    pts = np.asarray(pts, float)
    t = np.asarray(t_s, float)
    k = np.clip(np.floor(t / segment_s).astype(int), 0, len(pts) - 2)
    s = _quintic(t / segment_s - k)[:, None]
    return pts[k] + s * (pts[k + 1] - pts[k])


def path_duration_s(laps=3, segment_s=2.0) -> float:
    """Length of :func:`rectangle_laps`, s."""
    return (2 * laps * 4 + 2) * segment_s


@dataclass(frozen=True)
class PoseScene:
    """Truth, reference and sources of :func:`crane_pose_scene` (all :class:`optivib.pose.Trajectory`).

    ``frames`` holds the true frame transforms and lever arm: ``slam_R, slam_t, slam_scale``
    (world -> slam map), ``marker_R, marker_t`` (world -> mocap), ``lever_m`` (marker -> TCP in the
    marker's body frame), and the per-DOF noise of each source.
    """

    truth: object
    reference: object
    sources: tuple
    frames: dict = field(default_factory=dict)


def _noisy(rng, t, p, rot, sig_p, sig_r, dropouts, name, frame):
    from scipy.spatial.transform import Rotation

    from ..pose import Trajectory

    n = t.size
    p_n = p + rng.normal(0.0, 1.0, (n, 3)) * np.asarray(sig_p)
    dr = rng.normal(0.0, 1.0, (n, 3)) * np.asarray(sig_r)
    q = (Rotation.from_rotvec(dr) * rot).as_quat()
    valid = np.ones(n, bool)
    for a, b in dropouts:
        valid &= ~((t >= a) & (t < b))
    cov = np.zeros((n, 6, 6))
    cov[:, np.arange(3), np.arange(3)] = np.asarray(sig_p, float) ** 2
    cov[:, np.arange(3, 6), np.arange(3, 6)] = np.asarray(sig_r, float) ** 2
    traj = Trajectory.from_arrays(t, p_n, q, valid=valid, frame=frame, name=name, cov=cov)
    reason = np.where(traj.valid, "ok", "dropout").astype(object)
    import dataclasses

    return dataclasses.replace(traj, reason=reason)


def crane_pose_scene(*, rate_hz: float = 30.0, seed: int = 0, slam_scale: float = 1.0,
                     slam_sigma_m=(0.004, 0.004, 0.010), slam_sigma_rad=(0.002, 0.002, 0.004),
                     marker_sigma_m=(0.001, 0.002, 0.006), marker_sigma_rad=(0.006, 0.006, 0.003),
                     reference_sigma_m=0.0005, reference_sigma_rad=0.0005,
                     slam_dropouts=((20.0, 23.0),), marker_dropouts=((8.0, 9.5), (21.0, 22.0)),
                     lever_m=(0.10, -0.05, 0.20), laps: int = 3, segment_s: float = 2.0) -> PoseScene:
    """The synthetic scene (module docstring); rates, noise per DOF, dropouts and frames as given."""
    from scipy.spatial.transform import Rotation

    from ..pose import Trajectory

    rng = np.random.default_rng([seed, 11])
    T = path_duration_s(laps, segment_s)
    t = np.arange(0.0, T, 1.0 / rate_hz)
    p = rectangle_laps(t, laps=laps, segment_s=segment_s)
    # orientation: the tool faces the wall (+x) and tilts a few degrees with the motion
    v = np.gradient(p, t, axis=0)
    tilt = np.column_stack([0.15 * np.sin(2 * np.pi * t / (4 * segment_s)), 0.8 * v[:, 2], 0.8 * v[:, 1]])
    base = Rotation.from_euler("ZYX", [175.0, -10.0, 5.0], degrees=True)  # yaw near 180 deg: the wrap is exercised
    rot = Rotation.from_rotvec(tilt) * base
    truth = Trajectory.from_arrays(t, p, rot.as_quat(), frame="world", name="truth")
    reference = _noisy(rng, t, p, rot, (reference_sigma_m,) * 3, (reference_sigma_rad,) * 3, (), "reference",
                       "world")
    # SLAM: the camera is at the TCP; its map frame is world -> slam: x_s = s R x + t
    R_s = Rotation.from_euler("xyz", [3.0, -2.0, 40.0], degrees=True)
    t_s_m = np.array([-1.5, 0.7, 0.3])
    p_slam = slam_scale * R_s.apply(p) + t_s_m
    slam = _noisy(rng, t, p_slam, R_s * rot, np.asarray(slam_sigma_m) * slam_scale, slam_sigma_rad, slam_dropouts,
                  "slam", "slam_map")
    # marker: fixed to the TCP with a lever arm, seen in the mocap frame; x_m = R x + t
    lever = np.asarray(lever_m, float)
    p_marker_world = p - rot.apply(lever)  # TCP = marker + R lever
    R_m = Rotation.from_euler("xyz", [0.0, 0.0, -90.0], degrees=True)
    t_m = np.array([2.0, 5.0, 0.0])
    marker = _noisy(rng, t, R_m.apply(p_marker_world) + t_m, R_m * rot, marker_sigma_m, marker_sigma_rad,
                    marker_dropouts, "marker", "mocap")
    frames = dict(slam_R=R_s.as_matrix(), slam_t=t_s_m, slam_scale=slam_scale, marker_R=R_m.as_matrix(),
                  marker_t=t_m, lever_m=lever, slam_sigma_m=slam_sigma_m, slam_sigma_rad=slam_sigma_rad,
                  marker_sigma_m=marker_sigma_m, marker_sigma_rad=marker_sigma_rad,
                  duration_s=T, rate_hz=rate_hz)
    return PoseScene(truth=truth, reference=reference, sources=(slam, marker), frames=frames)


@dataclass(frozen=True)
class CraneFusionResult:
    """What :func:`run_crane_fusion` found: frame fits (Table II), weights (III), fused pose, errors (IV-V)."""

    icp_fits: dict
    time_fits: dict
    lever: object
    weights: object
    fused: object
    errors: dict
    errors_both: dict
    aligned: tuple
    variance_ratio: np.ndarray


def run_crane_fusion(scene: PoseScene, *, calibration_window_s=(0.0, 20.0), slam_scale: bool = False,
                     max_age_s: float | None = None) -> CraneFusionResult:
    """Calibrate the sources' frames to the reference, estimate the marker's lever arm, fuse, score.

    1. Table II: ICP of each source's positions onto the reference's (no time correspondence), RMS;
    2. frames from time correspondences (Umeyama; with scale for the SLAM map if ``slam_scale``), the
       marker's lever arm in its body frame from the aligned marker poses and the reference TCP, and
       the marker poses moved to the TCP;
    3. per-DOF weights from the errors against the reference over ``calibration_window_s`` (Table III);
    4. confidence-weighted fusion with the fallback logic;
    5. Tables IV-V: mean and max absolute errors per DOF of each source and of the fused pose against
       the truth, and the ratio of the measured error variance to the fused variance (FUSED samples).
    """
    from ..pose import (align_trajectories, apply_lever_arm, fuse, icp, lever_arm, pose_errors,
                        rotation_error, weights_from_reference)

    ref = scene.reference
    slam, marker = scene.sources
    fit_slam = align_trajectories(slam, ref, scale=slam_scale)
    slam_w = fit_slam.apply_trajectory(slam, frame="world")
    # the marker sits on the TCP with a lever arm l (body frame): tool = p + R l.  The frame and l are
    # found together by alternating least squares: the frame from the tool points (Umeyama), then l with a
    # free constant offset from the marker poses in that frame (observable through orientation changes)
    t_ok = marker.t_s
    ref_at = np.column_stack([np.interp(t_ok, ref.t_s[ref.valid], ref.position_m[ref.valid, j]) for j in range(3)])
    l_m = np.zeros(3)
    for _ in range(20):
        fit_tcp = align_trajectories(apply_lever_arm(marker, l_m), ref)
        lev = lever_arm(fit_tcp.apply_trajectory(marker, frame="world"), ref_at, offset=True)
        step = lev.l_m - l_m
        l_m = lev.l_m
        if np.linalg.norm(step) < 1e-7:
            break
    fit_marker = align_trajectories(marker, ref)
    tcp_w = fit_tcp.apply_trajectory(apply_lever_arm(marker, l_m), frame="world")
    sources = (slam_w, tcp_w)
    # Table II: ICP without correspondences, started from the rough frames (the laps are nearly symmetric,
    # so ICP alone cannot tell a lap from its mirror image: it says so)
    icp_fits = {"slam": icp(slam.position_m[slam.valid], ref.position_m[ref.valid], scale=slam_scale, init=fit_slam),
                "marker": icp(marker.position_m[marker.valid], ref.position_m[ref.valid], init=fit_marker)}
    w = weights_from_reference(sources, ref, window=calibration_window_s)
    age = max_age_s if max_age_s is not None else 1.5 / scene.frames["rate_hz"]
    # a gap longer than the freshness limit is a dropout: never interpolate across a missing sample
    fused = fuse(sources, weights=w, t_s=ref.t_s, max_age_s=age, max_gap_s=age)
    errors = {s.name: pose_errors(s, scene.truth) for s in sources}
    errors["fused"] = pose_errors(fused.traj, scene.truth)
    both = fused.state == "FUSED"
    truth = scene.truth
    if not np.array_equal(fused.traj.t_s, truth.t_s) or any(not np.array_equal(s.t_s, truth.t_s) for s in sources):
        raise OptivibError("run_crane_fusion: sources, fused pose and truth must share one time base")
    # the same comparison on the samples where both sources were available (the fusion proper)
    errors_both = {s.name: pose_errors(s.select(both), truth) for s in sources}
    errors_both["fused"] = pose_errors(fused.traj.select(both), truth)
    e_pos = fused.traj.position_m[both] - truth.position_m[both]
    e_rot = rotation_error(fused.traj.quat_xyzw[both], truth.quat_xyzw[both])
    measured = np.concatenate([e_pos.var(axis=0), e_rot.var(axis=0)])
    predicted = np.mean(fused.variance[both], axis=0)
    return CraneFusionResult(icp_fits=icp_fits, time_fits={"slam": fit_slam, "marker": fit_marker, "tcp": fit_tcp},
                             lever=lev,
                             weights=w, fused=fused, errors=errors, errors_both=errors_both, aligned=sources,
                             variance_ratio=measured / predicted)
