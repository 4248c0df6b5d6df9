"""The demo's contact sensors: encoders and IMU consistent with the video, the reference TCP, comparison, fusion.

The boom of the demo moves by its kinematic model (:func:`optivib.report._demo.boom_motion`);
:func:`optivib.synth.sensor_recordings` records what its joint encoders (1000 Hz) and an
accelerometer on the last boom (500 Hz, with bias and noise, turning with the boom) would
see, on a sensor clock that runs ``sensor_clock_offset_s`` ahead of the camera.  From the
files written, as a user would: the reference TCP (encoders + model + IMU vibration,
Yang et al. Section 4.3), its clock offset to the camera found by cross-correlation, the
camera's vertical displacement compared with it (their Figs. 9/14), and the camera fused
with the IMU (Kalman filter + RTS smoother).  Everything is scored against the truth.
"""

from __future__ import annotations

import contextlib
import csv
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

__all__ = ["SensorDemo", "run_sensor_demo"]


@dataclass(frozen=True)
class SensorDemo:
    """Numbers of the contact-sensor part of the demo (mm, s).

    Attributes
    ----------
    offset_s, sigma_offset_s, true_offset_s : float
        Estimated clock offset of the reference onto the camera clock (``t_cam = t_ref + offset``),
        its sigma and the truth.
    comparison : Comparison
        Camera Z against the reference Z (:func:`optivib.align.compare_series`).
    errors_mm : dict
        RMS error about the mean against the true TCP Z for ``camera`` (interpolated to the IMU
        rate), ``reference`` (encoders + IMU), ``fused`` (camera + IMU) and ``imu_only`` (band-passed
        double integration: vibration only), on the IMU samples inside the video.
    vib_errors_mm : dict
        RMS error of the reference's vibration Z against the true vibration with the IMU axes
        rotated into the world frame (``rotated``) and as measured (``raw``, the paper's way).
    fused_sigma_honesty : float
        std(error / sigma) of the fused displacement.
    nis_mean : float
        Mean normalised innovation squared of the fusion (1 when consistent).
    files : dict
    """

    offset_s: float
    sigma_offset_s: float
    true_offset_s: float
    comparison: object
    errors_mm: dict
    vib_errors_mm: dict
    fused_sigma_honesty: float
    nis_mean: float
    files: dict = field(default_factory=dict)


def _write_sensor_csvs(out: Path, rec: dict, joint_names) -> dict:
    from ..io import atomic_write

    files = {"encoders": out / "encoders.csv", "imu": out / "imu.csv"}
    with contextlib.ExitStack() as stack:
        f = stack.enter_context(atomic_write(files["encoders"]))
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["t_s", *joint_names])
        e = rec["encoders"]
        deg = np.rad2deg(e["q_rad"])
        for t, row in zip(e["t_s"], deg):
            w.writerow([f"{t:.6f}", *(f"{v:.6f}" for v in row)])
        f = stack.enter_context(atomic_write(files["imu"]))
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["t_s", "ax", "ay", "az"])
        i = rec["imu"]
        for t, row in zip(i["t_s"], i["f_m_s2"]):
            w.writerow([f"{t:.6f}", *(f"{v:.6f}" for v in row)])
    return files


def _rms_about_mean(e) -> float:
    e = np.asarray(e, float)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean((e - e.mean()) ** 2))) if e.size else float("nan")


def run_sensor_demo(config, motion, out: Path, targets_csv: Path, *, seed: int = 0) -> SensorDemo:
    """Synthesise the sensors of ``motion`` (:func:`optivib.report._demo.boom_motion` of ``config``: the boom
    the video shows), write them, and run reference, alignment, comparison and fusion on the files."""
    from ..align import compare_series, estimate_offset
    from ..fusion import fuse_imu_vision, imu_only, vision_only
    from ..io import atomic_write
    from ..kinematics._reference import imu_world_acceleration, reference_tcp, write_reference_rows
    from ..sensors import read_sensor_table
    from ..synth import sensor_recordings
    from ._compare_plots import plot_difference, plot_overlay

    c = config
    chain = motion.chain
    off = float(c.sensor_clock_offset_s)
    # the sensors run from 0.5 s before the video to 0.5 s after it (true time)
    rec = sensor_recordings(motion, -0.5, c.duration_s + 0.5, encoder_rate_hz=c.encoder_rate_hz,
                            imu_rate_hz=c.imu_rate_hz, encoder_noise_rad=math.radians(c.encoder_noise_deg),
                            accel_noise_m_s2=c.accel_noise_m_s2, accel_bias_m_s2=c.accel_bias_m_s2,
                            mount=_mount(c.imu_mount_rpy_deg), clock_offset_s=off, seed=seed)
    files = _write_sensor_csvs(out, rec, chain.joint_names)
    enc = read_sensor_table(files["encoders"], kind="encoder", channels=list(chain.joint_names), angle_unit="deg")
    imu = read_sensor_table(files["imu"], kind="imu", channels=["ax", "ay", "az"], accel_unit="m/s2")
    # at rest from the start of the sensor record until the motion starts (sensor clock)
    rest = (-0.45 + off, c.motion_start_s - 0.05 + off)
    ref = reference_tcp(enc, imu, chain, band_hz=c.imu_band_hz, stationary_s=rest,
                        mount_rpy_deg=c.imu_mount_rpy_deg)
    # the paper's construction, IMU axes rotated and as measured: what the IMU's axes see of the vibration
    rot = reference_tcp(enc, imu, chain, band_hz=c.imu_band_hz, stationary_s=rest,
                        mount_rpy_deg=c.imu_mount_rpy_deg, method="paper")
    raw = reference_tcp(enc, imu, chain, band_hz=c.imu_band_hz, stationary_s=rest, rotate=False, method="paper")
    files["reference"] = out / "reference.csv"
    with atomic_write(files["reference"]) as f:
        write_reference_rows(f, ref)

    # camera: vertical displacement up = -dy_mm (image y is down)
    with open(targets_csv, newline="", encoding="utf-8") as f:
        rows = [r for r in csv.DictReader(f) if r["valid"] == "1"]
    t_cam = np.array([float(r["t_s"]) for r in rows])
    z_cam_mm = -np.array([float(r["dy_mm"]) for r in rows])
    sig_cam_mm = np.array([float(r["sigma_mm"]) for r in rows])
    z0 = chain.fk(motion.q0_rad[None]).position_m[0, 2]
    z_ref_mm = (ref.xyz_m[:, 2] - z0) * 1000.0
    # the clock offset from the vibration the camera and the accelerometer both see: the camera's Z against the
    # IMU's vertical displacement (band-passed double integration), both in the vibration band.  (Against the
    # reference Z instead, the encoders' white noise makes it ~4x less precise.)
    a_world, _, _ = imu_world_acceleration(enc, imu, chain, stationary_s=rest, mount_rpy_deg=c.imu_mount_rpy_deg)
    imu_vib_all = imu_only(imu.t_s, a_world[:, 2], c.imu_band_hz).disp_m
    align_band = (max(c.band_hz[0], c.imu_band_hz[0]), min(c.band_hz[1], c.imu_band_hz[1]))
    offset = estimate_offset(t_cam, z_cam_mm, imu.t_s, imu_vib_all * 1000.0, max_offset_s=min(1.0, 0.4 * c.duration_s),
                             band_hz=align_band)
    cmp = compare_series(t_cam, z_cam_mm, ref.t_s, z_ref_mm, sigma_vis=sig_cam_mm, offset=offset, remove="mean",
                         f_max_hz=c.band_hz[1], unit="mm")
    files["overlay_png"] = out / "camera_vs_reference.png"
    files["difference_png"] = out / "camera_minus_reference.png"
    plot_overlay(cmp, files["overlay_png"], labels=("camera", "encoders + IMU"), ylabel="Z (mm, up)",
                 title="TCP vertical displacement: camera vs contact reference (aligned)")
    plot_difference(cmp, files["difference_png"], ylabel="camera - reference (mm)",
                    title="camera minus contact reference")

    # fusion on the IMU clock: the camera's times mapped with the estimated offset
    t_cam_on_imu = t_cam - offset.offset_s
    # the accelerometer's white noise is a data-sheet value; here the one it was synthesised with
    fused = fuse_imu_vision(imu.t_s, a_world[:, 2], t_cam_on_imu, z_cam_mm / 1000.0, sig_cam_mm / 1000.0,
                            accel_noise_m_s2=c.accel_noise_m_s2)
    inside = (imu.t_s >= t_cam_on_imu[0]) & (imu.t_s <= t_cam_on_imu[-1])
    t_imu = imu.t_s[inside]
    t_true = t_imu - off
    true_z_mm = (motion.position_m(t_true)[:, 2] - z0) * 1000.0
    cam_i = vision_only(t_imu, t_cam_on_imu, z_cam_mm / 1000.0) * 1000.0
    ref_i = np.interp(t_imu, ref.t_s, z_ref_mm)
    fus_i = fused.disp_m[inside] * 1000.0
    imu_vib = imu_vib_all[inside] * 1000.0
    true_vib_mm = motion.vibration(t_true)[:, 2] * 1000.0
    errors = {"camera": _rms_about_mean(cam_i - true_z_mm), "reference": _rms_about_mean(ref_i - true_z_mm),
              "fused": _rms_about_mean(fus_i - true_z_mm), "imu_only": _rms_about_mean(imu_vib - true_z_mm),
              "imu_only_vs_vibration": _rms_about_mean(imu_vib - true_vib_mm)}
    e_f = fus_i - true_z_mm
    honesty = float(np.std((e_f - e_f.mean()) / (fused.sigma_m[inside] * 1000.0)))
    # the free vibration after the stop (no rigid motion, shock transient over): what the IMU's axes see of it
    tv = ref.t_s - off
    sel = (tv > c.motion_stop_s + 0.5) & (tv < c.duration_s - 0.5)
    true_ref_vib = motion.vibration(tv[sel])[:, 2] * 1000.0
    vib = {"rotated": _rms_about_mean(rot.xyz_vib_m[sel, 2] * 1000.0 - true_ref_vib),
           "raw": _rms_about_mean(raw.xyz_vib_m[sel, 2] * 1000.0 - true_ref_vib),
           "vibration_rms": float(np.sqrt(np.mean(true_ref_vib ** 2))) if true_ref_vib.size else float("nan")}
    files["fused"] = out / "fused.csv"
    with atomic_write(files["fused"]) as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["t_s", "Z_mm", "sigma_mm", "true_Z_mm"])
        for t, z, s, zt in zip(t_imu, fus_i, fused.sigma_m[inside] * 1000.0, true_z_mm):
            w.writerow([f"{t:.6f}", f"{z:.6f}", f"{s:.6g}", f"{zt:.6f}"])
    return SensorDemo(offset_s=offset.offset_s, sigma_offset_s=offset.sigma_offset_s, true_offset_s=-off,
                      comparison=cmp, errors_mm=errors, vib_errors_mm=vib, fused_sigma_honesty=honesty,
                      nis_mean=float(fused.nis_mean), files=files)


def _mount(rpy_deg):
    from ..sensors import mount_rotation

    return mount_rotation(rpy_deg)


def sensor_markdown(s: SensorDemo, config) -> list[str]:
    """The report section of the contact sensors."""
    c = config
    cm = s.comparison
    pv = ", ".join(f"{f:.3f}" if math.isfinite(f) else "-" for f in cm.peak_f_vision_hz[:3]) or "none"
    pr = ", ".join(f"{f:.3f}" if math.isfinite(f) else "-" for f in cm.peak_f_reference_hz[:3]) or "none"
    e = s.errors_mm
    return [
        "## Camera against the contact sensors",
        "",
        f"The boom's joints move by the concrete-pump model (Yang et al., Table 1) from "
        f"({', '.join(f'{v:g}' for v in c.boom_q0_deg)})°; joint encoders ({c.encoder_rate_hz:g} Hz, noise "
        f"{c.encoder_noise_deg:g}°) and an accelerometer on the last boom ({c.imu_rate_hz:g} Hz, noise "
        f"{c.accel_noise_m_s2:g} m/s², bias {', '.join(f'{v:g}' for v in c.accel_bias_m_s2)} m/s²) were "
        f"synthesised, on a clock {c.sensor_clock_offset_s:g} s ahead of the camera "
        "(`encoders.csv`, `imu.csv`). The reference TCP (`reference.csv`, as `optivib reference` writes it) "
        f"is the rigid TCP from the encoders plus the IMU vibration ({c.imu_band_hz[0]:g}-{c.imu_band_hz[1]:g} Hz, "
        "frequency-domain double integration).",
        "",
        f"* clock offset by cross-correlation of the camera's Z with the IMU's vertical vibration "
        f"({max(c.band_hz[0], c.imu_band_hz[0]):g}-{min(c.band_hz[1], c.imu_band_hz[1]):g} Hz): "
        f"{s.offset_s * 1000:+.3f} ± {s.sigma_offset_s * 1000:.3f} ms (true {s.true_offset_s * 1000:+.3f} ms)",
        "",
        "| camera Z - reference Z | value |",
        "|---|---|",
        f"| samples | {cm.n} |",
        f"| mean | {cm.mean:.4f} mm |",
        f"| RMS | {cm.rms:.4f} mm |",
        f"| std | {cm.std:.4f} mm |",
        f"| max abs | {cm.max_abs:.4f} mm |",
        f"| correlation | {cm.correlation:.6f} |",
        f"| peaks camera / reference (paired by frequency, - none) | {pv} / {pr} Hz |",
        "",
        "Error against the true TCP Z (RMS about the mean, mm) on the IMU samples inside the video:",
        "",
        "| estimate | RMS error (mm) |",
        "|---|---|",
        f"| camera ({c.fps_hz:g} Hz frames, cubic interpolation to {c.imu_rate_hz:g} Hz) | {e['camera']:.4f} |",
        f"| contact reference (encoders + IMU) | {e['reference']:.4f} |",
        f"| IMU alone (band-passed double integration: no rigid motion) | {e['imu_only']:.4f} "
        f"({e['imu_only_vs_vibration']:.4f} against the vibration alone) |",
        f"| camera + IMU fused (Kalman + RTS) | {e['fused']:.4f} |",
        "",
        f"The fused σ: std(error/σ) = {s.fused_sigma_honesty:.2f}, mean NIS {s.nis_mean:.2f}.",
        "",
        f"The IMU turns with the boom: rotating its axes into the world frame with the encoders' pose gives a "
        f"vertical vibration error of {s.vib_errors_mm['rotated']:.4f} mm RMS; taking its z axis as vertical "
        f"(the paper's way) {s.vib_errors_mm['raw']:.4f} mm, of a {s.vib_errors_mm['vibration_rms']:.3f} mm RMS "
        "vibration.",
        "",
        "`camera_vs_reference.png`, `camera_minus_reference.png`: the aligned curves and their difference; "
        "`fused.csv`: the fused displacement with σ and the truth.",
        "",
    ]


def run_pose_demo(out: Path, *, seed: int = 0):
    """The 6-DOF part: the synthetic crane scene through frame calibration, weights and fusion with fallback.

    Writes ``pose_trajectories.png`` and ``pose_dof.png``; returns ``(scene, result, files)``.
    """
    from ..synth._crane import crane_pose_scene, run_crane_fusion
    from ._pose_plots import plot_pose_dof, plot_pose_trajectories

    scene = crane_pose_scene(seed=seed)
    res = run_crane_fusion(scene)
    files = {"pose_trajectories_png": out / "pose_trajectories.png", "pose_dof_png": out / "pose_dof.png"}
    plot_pose_trajectories(res.aligned, scene.reference, fused=res.fused.traj, path=files["pose_trajectories_png"],
                           title="TCP: SLAM, marker (after frame calibration and lever arm), fused, reference")
    plot_pose_dof(res.fused, res.aligned, scene.reference, path=files["pose_dof_png"],
                  title="6 DOF over time (fallback shaded)")
    return scene, res, files


def pose_markdown(scene, res) -> list[str]:
    """The report section of the 6-DOF fusion."""
    from collections import Counter

    from ..pose import errors_markdown

    f = scene.frames
    states = Counter(res.fused.state)
    return [
        "## 6-DOF TCP pose: two visual sources fused (Mäkinen et al.)",
        "",
        f"A 6-DOF TCP runs the paper's test path ({f['duration_s']:g} s: rectangle laps, closer to the wall, laps, "
        f"back) at {f['rate_hz']:g} Hz, seen by a SLAM-like source in its own map frame and a marker on the TCP "
        "(lever arm) in a mocap frame, with noise per DOF and dropouts; the reference has encoder-like noise. "
        "Frames by Umeyama (then ICP, Table II), the lever arm with the frame, weights from the reference "
        "over the first 20 s (Table III), confidence-weighted fusion with fallback.",
        "",
        f"* ICP RMS: SLAM {1000 * res.icp_fits['slam'].rms_m:.2f} mm, marker {1000 * res.icp_fits['marker'].rms_m:.2f} "
        "mm (its own points: the lever arm swings them)",
        f"* lever arm ({', '.join(f'{1000 * v:.1f}' for v in res.lever.l_m)}) ± "
        f"({', '.join(f'{1000 * v:.1f}' for v in res.lever.sigma_l_m)}) mm, true "
        f"({', '.join(f'{1000 * v:.0f}' for v in f['lever_m'])}) mm",
        "* states: " + ", ".join(f"{k} {v}" for k, v in states.items()) + "; transitions: "
        + "; ".join(f"{t:.2f} s {a} → {b}" for t, a, b in res.fused.transitions),
        "* measured / predicted fused variance per DOF: " + ", ".join(f"{v:.2f}" for v in res.variance_ratio),
        "",
        res.weights.to_markdown(),
        "",
        "Errors against the truth where both sources were available:",
        "",
        errors_markdown([res.errors_both[k] for k in ("slam", "marker", "fused")], heading_level=3),
        "",
        "`pose_trajectories.png` (Fig. 5), `pose_dof.png` (Figs. 6-8).",
        "",
    ]
