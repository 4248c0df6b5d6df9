"""The ``optivib demo``: render a vibrating boom tip, track it from a real video file, report against the truth.

A concrete-pump boom section lifts its tip by 120 mm; hydraulic shocks at
the start and the stop of the motion excite two damped bending modes in the
2-25 Hz band, the transient vibration Yang et al. [1]_ measure at the tool
centre point (their Sec. 1 and 5: start-up and stop, vertical Z).  The
recording is rendered exactly (:mod:`optivib.synth`), encoded into a video
file, decoded and tracked by :func:`optivib.measure.measure_video`, and the
result is compared with the ground truth: errors and sigma honesty
(:func:`optivib.evaluate.compare_to_truth`), the Cramér-Rao bound
(:func:`optivib.evaluate.crlb_translation`) and the modal frequencies from
the spectrum of the free vibration after the stop (:mod:`optivib.signal`).

References
----------
.. [1] S. Yang, W. Huang, J. Zhang, B. Xu, Y. Wang, Q. Wang, "A vision-based
   vibration measurement method for large hydraulic manipulator", State Key
   Laboratory of Fluid Power and Mechatronic System, Zhejiang University
   (preprint), Sec. 1 and 5.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from .._errors import OptivibError

__all__ = ["DemoConfig", "DemoResult", "boom_motion", "boom_trajectory", "demo_scene", "run_demo"]

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class DemoConfig:
    """Settings of the demo recording (defaults: 640x480, 100 fps, 8 s, two modes at 3.2 and 11.7 Hz).

    Lengths of the motion are in mm on the boom (object space) and converted
    with ``mm_per_px``; image quantities carry ``_px``.  ``y`` is the image
    row (down), so the lift shows as a negative ``dy``.

    Attributes
    ----------
    image_shape : (int, int)
        ``(height, width)``, px.
    fps_hz, duration_s : float
        Frame rate, Hz, and length of the record, s.
    center_xy_px : (float, float)
        Marker position (centroid of its inner corners) before the motion, px.
    squares : (int, int)
        Marker squares ``(cols, rows)``; the board has ``(cols-1) x (rows-1)``
        inner corners.
    square_px : float
        Side of one marker square in the image, px.
    mm_per_px : float
        Object-space scale (the tracker's ``--scale``), mm/px.
    lift_mm : (float, float)
        Rigid displacement of the tip by the motion ``(x, y)``, mm.
    motion_start_s, motion_stop_s : float
        The motion (a minimum-jerk profile) runs between these times, s.
    modes : tuple of (f_hz, zeta)
        Natural frequency, Hz, and damping ratio of each bending mode.
    start_amplitude_mm, stop_amplitude_mm : tuple of float
        Initial amplitude of each mode's free decay excited at the start and
        at the stop of the motion (vertical, image-down positive), mm.
    horizontal_ratio : float
        Horizontal vibration as a fraction of the vertical one.
    blur_sigma_px, noise_sigma : float
        Optical blur, px, and sensor noise, grey levels.
    codec, crf, preset, pix_fmt : str, int, str, str
        Video encoding (:func:`optivib.synth.write_video`); ``crf=0`` with
        libx264 is lossless.
    video_name : str
        File name of the recording in the output folder.
    band_hz : (float, float)
        Frequency band searched for spectral peaks, Hz.
    boom_q0_deg : tuple of float
        Joint angles of the concrete-pump model (phi0..phi3) before the motion, deg.
    encoder_rate_hz, imu_rate_hz : float
        Sampling rates of the joint encoders and the accelerometer (the paper: 1000 and 500 Hz).
    encoder_noise_deg, accel_noise_m_s2 : float
        White noise of the encoders, deg, and of the accelerometer, m/s^2.
    accel_bias_m_s2 : (3,)
        Accelerometer bias (IMU axes), m/s^2.
    imu_mount_rpy_deg : (3,)
        The IMU's rotation on the last boom (roll -90: its z axis normal to the boom's top face).
    sensor_clock_offset_s : float
        The sensors' clock runs this much ahead of the camera's, s (found again by alignment).
    imu_band_hz : (float, float)
        Vibration band of the IMU integration, Hz.
    shock_rise_s : float
        Rise time of the hydraulic shocks that excite the modes, s.
    """

    image_shape: tuple[int, int] = (480, 640)
    fps_hz: float = 100.0
    duration_s: float = 8.0
    center_xy_px: tuple[float, float] = (320.4, 300.7)
    squares: tuple[int, int] = (4, 4)
    square_px: float = 24.0
    mm_per_px: float = 2.5
    lift_mm: tuple[float, float] = (15.0, -120.0)
    motion_start_s: float = 1.0
    motion_stop_s: float = 4.5
    modes: tuple[tuple[float, float], ...] = ((3.2, 0.02), (11.7, 0.02))
    start_amplitude_mm: tuple[float, ...] = (4.0, 1.5)
    stop_amplitude_mm: tuple[float, ...] = (-6.0, -2.5)
    horizontal_ratio: float = 0.25
    blur_sigma_px: float = 0.8
    noise_sigma: float = 2.0
    codec: str = "libx264"
    crf: int = 0
    preset: str = "ultrafast"
    pix_fmt: str = "yuv420p"
    video_name: str = "recording.mp4"
    band_hz: tuple[float, float] = (2.0, 25.0)
    boom_q0_deg: tuple[float, ...] = (0.0, 40.0, -80.0, 60.0)
    encoder_rate_hz: float = 1000.0
    imu_rate_hz: float = 500.0
    encoder_noise_deg: float = 0.002
    accel_noise_m_s2: float = 0.02
    accel_bias_m_s2: tuple[float, float, float] = (0.03, -0.02, 0.05)
    imu_mount_rpy_deg: tuple[float, float, float] = (-90.0, 0.0, 0.0)
    sensor_clock_offset_s: float = 0.137
    imu_band_hz: tuple[float, float] = (1.0, 30.0)
    shock_rise_s: float = 0.01

    @property
    def n_frames(self) -> int:
        return int(round(self.duration_s * self.fps_hz))

    @property
    def board_size(self) -> tuple[int, int]:
        """Inner corners ``(cols, rows)``."""
        return (self.squares[0] - 1, self.squares[1] - 1)

    @property
    def modal_f_hz(self) -> np.ndarray:
        return np.array([f for f, _ in self.modes], dtype=float)

    def with_duration(self, duration_s: float) -> "DemoConfig":
        """The same story in ``duration_s`` seconds: motion start and stop scale with the record."""
        if not (math.isfinite(duration_s) and duration_s > 0):
            raise OptivibError(f"duration {duration_s!r}: expected a positive length in s")
        k = duration_s / self.duration_s
        return dataclasses.replace(self, duration_s=float(duration_s), motion_start_s=self.motion_start_s * k,
                                   motion_stop_s=self.motion_stop_s * k)

    def check(self) -> None:
        """Raise :class:`OptivibError` for settings the demo cannot render or analyse."""
        if not (0 <= self.motion_start_s < self.motion_stop_s < self.duration_s):
            raise OptivibError(f"motion {self.motion_start_s:g}-{self.motion_stop_s:g} s: must lie inside the "
                               f"{self.duration_s:g} s record")
        n_free = self.n_frames - int(math.ceil(self.motion_stop_s * self.fps_hz - 1e-9))
        if n_free < 16:
            raise OptivibError(f"duration {self.duration_s:g} s: only {n_free} frames of free vibration after the "
                               "stop; at least 16 are needed for a spectrum (use a longer duration)")
        if self.n_frames < 40:
            raise OptivibError(f"duration {self.duration_s:g} s: {self.n_frames} frames; the tracker needs at "
                               "least 40 (30 for its reference template)")
        if not (len(self.start_amplitude_mm) == len(self.stop_amplitude_mm) == len(self.modes)):
            raise OptivibError("modes, start_amplitude_mm and stop_amplitude_mm must have one entry per mode")
        if not (isinstance(self.crf, (int, np.integer)) and 0 <= self.crf <= 51):
            raise OptivibError(f"crf {self.crf!r}: expected an integer 0..51 (0: lossless)")


def _modal_vibration_mm(config: DemoConfig):
    """Vertical modal vibration ``v(t)`` (image y, down +, mm) and its derivative, as functions of time.

    Each mode answers the hydraulic shock at the start and at the stop with a
    free decay ``A exp(-zeta w t) sin(w_d t)``, ``w = 2 pi f``,
    ``w_d = w sqrt(1 - zeta^2)`` (the impulse response of a damped oscillator),
    switched on smoothly by ``1 - exp(-(t / shock_rise_s)^2)``: a real shock
    has a rise time, and an instantaneous one would be a step in velocity
    (an acceleration impulse no accelerometer reproduces).
    """
    c = config
    events = [(float(c.motion_start_s), np.asarray(c.start_amplitude_mm, float)),
              (float(c.motion_stop_s), np.asarray(c.stop_amplitude_mm, float))]
    modes = [(2 * np.pi * f, z) for f, z in c.modes]
    rise = float(c.shock_rise_s)

    def v(t_s, deriv: bool = False):
        t = np.asarray(t_s, float).reshape(-1)
        out = np.zeros_like(t)
        for te, amps in events:
            tau = np.where(t >= te, t - te, 0.0)
            g = np.exp(-((tau / rise) ** 2)) if rise > 0 else np.zeros_like(tau)
            on = 1.0 - g
            don = 2.0 * tau / rise ** 2 * g if rise > 0 else np.zeros_like(tau)
            for (w, z), a in zip(modes, amps):
                wd = w * math.sqrt(1 - z * z)
                e = a * np.exp(-z * w * tau)
                x = e * np.sin(wd * tau)
                if deriv:
                    val = e * (wd * np.cos(wd * tau) - z * w * np.sin(wd * tau)) * on + x * don
                else:
                    val = x * on
                out += np.where(t >= te, val, 0.0)
        return out

    return v


def boom_motion(config: DemoConfig):
    """The boom's motion in the world frame (:class:`optivib.synth.BoomMotion`), consistent with the video.

    The concrete-pump model (Yang et al., Table 1) stands at ``boom_q0_deg``
    (slew 0: the boom moves in the world X-Z plane, which the camera sees
    face on: image x = world X, image y = -world Z).  The rigid motion is a
    minimum-jerk joint motion (``s(u) = 10u^3 - 15u^4 + 6u^5``, Flash & Hogan
    1985) of the three booms that moves the TCP by ``lift_mm`` (image axes:
    +15 mm along X, 120 mm up); the modal vibration (:func:`_modal_vibration_mm`)
    is added in world Z and, ``horizontal_ratio`` of it, in X.
    """
    from ..kinematics import load_model
    from ..synth import BoomMotion, solve_joint_step

    c = config
    chain = load_model("concrete-pump")
    q0 = np.deg2rad(np.asarray(c.boom_q0_deg, float))
    dp = np.array([c.lift_mm[0], 0.0, -c.lift_mm[1]]) / 1000.0
    dq = solve_joint_step(chain, q0, dp, joints=[1, 2, 3])
    v = _modal_vibration_mm(c)
    hr = float(c.horizontal_ratio)

    def world(vals):
        return np.column_stack([hr * vals, np.zeros_like(vals), -vals]) / 1000.0

    return BoomMotion(chain, q0, dq, float(c.motion_start_s), float(c.motion_stop_s),
                      lambda t: world(v(t)), lambda t: world(v(t, deriv=True)))


def boom_trajectory(config: DemoConfig) -> Callable[[np.ndarray], np.ndarray]:
    """The marker's image displacement ``t_s -> (n, 2)`` px: the TCP's motion (:func:`boom_motion`) seen face on."""
    c = config
    motion = boom_motion(c)
    p0 = motion.chain.fk(motion.q0_rad[None]).position_m[0]

    def trajectory(t_s: np.ndarray) -> np.ndarray:
        d_mm = (motion.position_m(np.asarray(t_s, float).reshape(-1)) - p0) * 1000.0
        return np.column_stack([d_mm[:, 0], -d_mm[:, 2]]) / c.mm_per_px

    return trajectory


def demo_scene(config: DemoConfig | None = None, seed: int = 0):
    """The demo recording as a :class:`optivib.synth.Scene` (also used by the benchmarks)."""
    from ..synth import CheckerboardTarget, Scene

    c = config or DemoConfig()
    c.check()
    tg = CheckerboardTarget(center_xy_px=c.center_xy_px, squares=c.squares, square_px=c.square_px,
                            trajectory=boom_trajectory(c), name="boom_tip")
    return Scene(image_shape=c.image_shape, targets=(tg,), n_frames=c.n_frames, fps_hz=c.fps_hz,
                 blur_sigma_px=c.blur_sigma_px, noise_sigma=c.noise_sigma, bit_depth=8, seed=int(seed))


@dataclass(frozen=True)
class DemoResult:
    """What :func:`run_demo` produced.

    Attributes
    ----------
    outdir : Path
    files : dict of str -> Path
        ``video``, ``truth``, ``points``, ``targets``, ``run``,
        ``displacement_png``, ``spectrum_png``, ``summary``, ``json``.
    config : DemoConfig
    seed : int
    comparison_mm, comparison_px : Comparison
        Errors of the measured displacement against the truth (from the CSV files).
    modal_f_hz : (n_modes,) ndarray
        True natural frequencies, Hz.
    peaks, true_peaks : Peaks
        Peaks of the spectrum of the measured / true ``dy_mm`` after the stop.
    matched_f_hz : (n_modes,) ndarray
        Detected peak nearest to each modal frequency, Hz (NaN if none).
    spectrum : Spectrum
        Spectrum of the measured ``dy_mm`` after the stop (``df_hz``, ``n_samples``).
    crlb_px : (2,) ndarray
        Cramér-Rao bound of the marker translation in one frame, px, from
        the whole frame.
    crlb_window_px : (2,) ndarray
        The same from the pixels of the tracker's target window only (what
        the tracker looks at), px.
    timing_s : dict
        Wall time of each stage and the total, s.
    measure : MeasureResult
    sensors : SensorDemo
        The contact-sensor part: reference TCP, clock offset, comparison, fusion
        (:mod:`optivib.report._demo_sensors`).
    pose : (PoseScene, CraneFusionResult)
        The 6-DOF part: the synthetic crane scene and its calibration and fusion.
    """

    outdir: Path
    files: dict
    config: DemoConfig
    seed: int
    comparison_mm: object
    comparison_px: object
    modal_f_hz: np.ndarray
    peaks: object
    true_peaks: object
    matched_f_hz: np.ndarray
    spectrum: object
    crlb_px: np.ndarray
    crlb_window_px: np.ndarray
    timing_s: dict = field(default_factory=dict)
    measure: object = None
    sensors: object = None
    pose: object = None


def _nearest(f_found: np.ndarray, f_true: np.ndarray) -> np.ndarray:
    f_found = np.asarray(f_found, float)
    if f_found.size == 0:
        return np.full(f_true.shape, np.nan)
    return np.array([f_found[np.argmin(np.abs(f_found - f))] for f in f_true])


def _free_vibration(series, t_from_s: float):
    """Samples of a :class:`~optivib.signal.Series` from ``t_from_s`` on (the boom at rest after the stop)."""
    keep = series.t_s >= t_from_s - 1e-9
    return series.values[keep]


def run_demo(outdir: str | os.PathLike = "optivib-demo", *, seed: int = 0, config: DemoConfig | None = None,
             progress: Callable[[int, int | None], None] | None = None) -> DemoResult:
    """Render, encode, track and report a synthetic recording of a vibrating boom tip.

    Parameters
    ----------
    outdir : path, default "optivib-demo"
        Output folder (created).  Receives the video, ``ground_truth.csv``,
        the outputs of :func:`optivib.measure.measure_video` (``points.csv``,
        ``targets.csv``, ``run.json``), ``displacement.png``,
        ``spectrum.png``, ``summary.md``, ``demo.json`` and ``report.html``
        (:func:`optivib.report.write_report`); every file is written atomically.
    seed : int, default 0
        Seed of the sensor noise.
    config : DemoConfig, optional
        Scene and analysis settings (default :class:`DemoConfig`).
    progress : callable, optional
        ``progress(done, total)`` over rendering + encoding and then
        tracking, ``total = 2 * n_frames``.

    Returns
    -------
    DemoResult

    Raises
    ------
    OptivibError
        Unusable settings (see :meth:`DemoConfig.check`) or an unwritable folder.

    Notes
    -----
    The modal frequencies are read from the spectrum of the *free vibration
    after the stop*, where the boom is at rest and each mode is a single
    damped sinusoid.  The whole record would not do: the start and stop
    transients of one mode interfere in the spectrum (fringes
    ``1 / (t_stop - t_start)`` apart, as wide as the modal peak) and the
    peak interpolation then misses the frequency by several per cent.
    """
    from ..evaluate import compare_to_truth, crlb_translation
    from ..io import atomic_write, ensure_output_dir
    from ._figure import save_figure
    from ..config import MeasureConfig, ScaleConfig, TargetConfig
    from ..measure import measure_video
    from ..signal import amplitude_spectrum, find_peaks, load_series
    from ..synth import write_ground_truth, write_video
    from ._displacement_plots import plot_displacement
    from ._spectrum_plots import plot_spectrum

    c = config or DemoConfig()
    c.check()
    t_all = time.perf_counter()
    out = ensure_output_dir(outdir)
    scene = demo_scene(c, seed)
    n = scene.n_frames
    files = {"video": out / c.video_name, "truth": out / "ground_truth.csv"}

    def phase(offset):
        if progress is None:
            return None
        return lambda done, total=None: progress(offset + done, 2 * n)

    timing = {}
    t0 = time.perf_counter()
    write_ground_truth(scene, files["truth"], mm_per_px=c.mm_per_px)
    write_video(scene, files["video"], codec=c.codec, crf=c.crf, pix_fmt=c.pix_fmt, preset=c.preset,
                progress=phase(0))
    timing["render_encode_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    config = MeasureConfig(target=TargetConfig(board=c.board_size, name="boom_tip"),
                           scale=ScaleConfig(mm_per_px=c.mm_per_px))
    res = measure_video(files["video"], out, config, progress=phase(n))
    files.update(points=res.files["points"], targets=res.files["targets"], run=res.files["run"])
    timing["decode_track_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    cmp_mm = compare_to_truth(files["targets"], files["truth"], unit="mm")
    cmp_px = compare_to_truth(files["targets"], files["truth"], unit="px")
    crlb = crlb_translation(scene, frame=0)
    crlb_window = crlb_translation(scene, frame=0, roi=_tracker_window(res.tracks[0], scene.image_shape))

    measured = load_series(files["targets"], "dy_mm")
    true = load_series(files["truth"], "dy_mm")
    seg = _free_vibration(measured, c.motion_stop_s)
    seg_true = _free_vibration(true, c.motion_stop_s)
    spec = amplitude_spectrum(seg, measured.fs_hz, unit="mm")
    spec_true = amplitude_spectrum(seg_true, true.fs_hz, unit="mm")
    f_lo, f_hi = c.band_hz
    peaks = find_peaks(spec, n_peaks=5, f_min_hz=f_lo, f_max_hz=f_hi)
    true_peaks = find_peaks(spec_true, n_peaks=5, f_min_hz=f_lo, f_max_hz=f_hi)
    matched = _nearest(peaks.f_hz, c.modal_f_hz)

    # displacement figure: measured vs true dy over the whole record (truth rows are indexed by frame)
    truth_dy = _column(files["truth"], "dy_mm")
    true_ref = truth_dy[cmp_mm.frame] - truth_dy[cmp_mm.reference_frame]
    files["displacement_png"] = out / "displacement.png"
    plot_displacement(cmp_mm.t_s, true_ref + cmp_mm.error[:, 1], cmp_mm.sigma, truth=true_ref,
                      path=files["displacement_png"], ylabel="dy (mm, down +)",
                      title=f"boom tip, vertical: measured from {c.video_name} vs ground truth")
    files["spectrum_png"] = out / "spectrum.png"
    fig = plot_spectrum(spec, peaks, title=f"dy after the stop (t \u2265 {c.motion_stop_s:g} s, "
                                           f"{spec.n_samples} samples, fs = {spec.fs_hz:g} Hz); "
                                           "dotted: true modal frequencies")
    for f in c.modal_f_hz:
        fig.axes[0].axvline(f, color="#2ca02c", linestyle=":", linewidth=1.0)
    save_figure(fig, files["spectrum_png"])
    timing["analysis_s"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    from ._demo_sensors import run_sensor_demo

    sensors = run_sensor_demo(c, boom_motion(c), out, files["targets"], seed=seed)
    files.update(sensors.files)
    timing["sensors_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    from ._demo_sensors import run_pose_demo

    pose_scene, pose, pose_files = run_pose_demo(out, seed=seed)
    files.update(pose_files)
    timing["pose_s"] = time.perf_counter() - t0
    timing["total_s"] = time.perf_counter() - t_all

    result = DemoResult(outdir=out, files=files, config=c, seed=int(seed), comparison_mm=cmp_mm,
                        comparison_px=cmp_px, modal_f_hz=c.modal_f_hz, peaks=peaks, true_peaks=true_peaks,
                        matched_f_hz=matched, spectrum=spec, crlb_px=crlb, crlb_window_px=crlb_window,
                        timing_s=timing, measure=res, sensors=sensors, pose=(pose_scene, pose))
    files["summary"] = out / "summary.md"
    files["json"] = out / "demo.json"
    with atomic_write(files["summary"]) as f:
        f.write(_summary_markdown(result, scene))
    with atomic_write(files["json"]) as f:
        json.dump(_json_record(result), f, indent=2)
        f.write("\n")
    from ._html import write_report

    files["report"] = write_report(out)  # the page to send on: every figure above, embedded
    logger.info("demo: wrote %d files to %s in %.1f s", len(files), out, timing["total_s"])
    return result


def _tracker_window(tracks, image_shape) -> tuple[int, int, int, int]:
    """``(x, y, w, h)`` of the tracker's target window in the reference frame, clipped to the frame."""
    x0, y0, w, h = (int(v) for v in tracks.settings["target_window_xywh_px"])
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x0 + w, image_shape[1]), min(y0 + h, image_shape[0])
    if x1 - x0 < 2 or y1 - y0 < 2:
        return (0, 0, image_shape[1], image_shape[0])
    return (x0, y0, x1 - x0, y1 - y0)


def _column(path: Path, name: str) -> np.ndarray:
    """One numeric column of a CSV written by write_ground_truth, indexed by frame."""
    import csv

    with open(path, newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    i = rows[0].index(name)
    return np.array([float(r[i]) for r in rows[1:]])


def _g(v, digits: int = 4) -> str:
    v = float(v)
    return "nan" if not math.isfinite(v) else f"{v:.{digits}g}"


def _summary_markdown(r: DemoResult, scene) -> str:
    c = r.config
    cm, cp = r.comparison_mm, r.comparison_px
    video = r.files["video"].name
    lossless = (c.codec == "libx264" and c.crf == 0) or c.codec == "ffv1"
    crlb_mm = r.crlb_px * c.mm_per_px
    eff = cp.rms_about_mean / r.crlb_window_px
    win = r.measure.tracks[0].settings.get("target_window_px", ["?", "?"])
    lines = [
        "# optivib demo: vibrating boom tip",
        "",
        f"A synthetic {c.duration_s:g} s recording of a checkerboard marker on the tip of a concrete-pump boom: "
        f"the tip lifts by {-c.lift_mm[1]:g} mm between {c.motion_start_s:g} s and {c.motion_stop_s:g} s, and "
        f"hydraulic shocks at the start and the stop excite two damped bending modes "
        f"({', '.join(f'{f:g} Hz' for f in c.modal_f_hz)}), the transient 2-25 Hz vibration Yang et al. "
        "measure at the boom tip.  The frames were rendered exactly, encoded into "
        f"`{video}` ({'lossless' if lossless else 'lossy'} {c.codec}"
        + (f", crf {c.crf}" if c.codec in ("libx264", "libx265") else "") + "), decoded and tracked by "
        "`optivib track`'s pipeline, and compared with `ground_truth.csv`.",
        "",
        "## Errors against ground truth",
        "",
        "Displacement of the marker (`dx_mm`, `dy_mm` of `targets.csv`; image axes, y down, so the lift is "
        "negative dy), all frames:",
        "",
        cm.to_markdown(),
        "",
        "The same in pixels:",
        "",
        cp.to_markdown(),
        "",
        f"* *bias* is the error of the reference frame itself (the datum: every displacement is relative to "
        f"frame {cm.reference_frame}), *RMS about mean* the frame-to-frame error without it.",
        "* *σ-honesty* is the standard deviation of error / reported σ: 1 when the reported σ describes the "
        f"error (± {1 / math.sqrt(2 * max(cm.n_valid, 1)):.2g} for {cm.n_valid} independent frames), above 1 "
        "when it is optimistic." + ("" if lossless else "  Lossy compression adds an error the tracker's σ "
                                    "(sensor noise only) does not contain."),
        f"* Cramér-Rao bound of the marker translation in one frame (noise σ {c.noise_sigma:g} grey levels "
        f"plus quantisation): x {_g(r.crlb_px[0])} px, y {_g(r.crlb_px[1])} px "
        f"({_g(crlb_mm[0])} / {_g(crlb_mm[1])} mm) from the whole frame; {_g(r.crlb_window_px[0])} / "
        f"{_g(r.crlb_window_px[1])} px from the tracker's {win[0]} x {win[1]} px target window"
        + (", which holds all the marker's information" if np.all(r.crlb_window_px <= 1.01 * r.crlb_px)
           else ", which leaves part of the marker out (its quiet zone's edge was not cleanly visible)")
        + f".  The tracker's scatter (RMS about mean) is {_g(eff[0], 3)} / {_g(eff[1], 3)} times the window's "
        "bound; the rest is the price of its least-squares fit on low-passed images (the anti-aliasing "
        "prefilter: without it the interpolation error makes the scatter larger).",
        "",
        "## Modal frequencies",
        "",
        f"Spectrum (`spectrum.png`) of `dy_mm` during the free vibration after the stop "
        f"(t ≥ {c.motion_stop_s:g} s: {r.spectrum.n_samples} samples), Hann window, bin spacing "
        f"df = {r.spectrum.df_hz:.4g} Hz; peak frequencies interpolated between bins (`optivib.signal.find_peaks`, "
        f"band {c.band_hz[0]:g}-{c.band_hz[1]:g} Hz).",
        "",
        "| mode | true f_n (Hz) | ζ | detected (Hz) | error (%) | peak of the true signal (Hz) |",
        "|---|---|---|---|---|---|",
    ]
    true_match = _nearest(r.true_peaks.f_hz, r.modal_f_hz)
    for i, ((f, z), fm, ft) in enumerate(zip(c.modes, r.matched_f_hz, true_match)):
        err = 100.0 * (fm - f) / f if math.isfinite(fm) else float("nan")
        lines.append(f"| {i + 1} | {f:.4f} | {z:g} | {_num(fm, '.4f')} | {_num(err, '+.3f')} | {_num(ft, '.4f')} |")
    lines += [
        "",
        "All peaks found in the band: "
        + (", ".join(f"{f:.3f} Hz ({a:.3g} mm)" for f, a in zip(r.peaks.f_hz, r.peaks.amplitude)) or "none") + ".",
        "The last column is the same analysis on the true signal: the difference between it and the modal "
        "frequency is the method's bias on a damped transient (the decay broadens the peak), the difference "
        "between it and *detected* is the measurement's.",
        "",
    ]
    if r.sensors is not None:
        from ._demo_sensors import sensor_markdown

        lines += sensor_markdown(r.sensors, c)
    if r.pose is not None:
        from ._demo_sensors import pose_markdown

        lines += pose_markdown(*r.pose)
    lines += [
        "## Settings",
        "",
        "| setting | value |",
        "|---|---|",
        f"| image | {c.image_shape[1]} x {c.image_shape[0]} px, 8 bit, {c.fps_hz:g} fps, {c.duration_s:g} s "
        f"({c.n_frames} frames) |",
        f"| marker | {c.squares[0]} x {c.squares[1]} squares ({c.board_size[0]} x {c.board_size[1]} inner corners) "
        f"of {c.square_px:g} px = {c.square_px * c.mm_per_px:g} mm, at ({c.center_xy_px[0]:g}, "
        f"{c.center_xy_px[1]:g}) px |",
        f"| scale | {c.mm_per_px:g} mm/px |",
        f"| motion | ({c.lift_mm[0]:g}, {c.lift_mm[1]:g}) mm (x, y), minimum jerk, {c.motion_start_s:g}-"
        f"{c.motion_stop_s:g} s |",
        "| modes | " + "; ".join(f"{f:g} Hz, ζ {z:g}, {a0:g} mm at start, {a1:g} mm at stop"
                               for (f, z), a0, a1 in zip(c.modes, c.start_amplitude_mm, c.stop_amplitude_mm))
        + f"; horizontal {c.horizontal_ratio:g} of vertical |",
        f"| optics and sensor | blur σ {c.blur_sigma_px:g} px, noise σ {c.noise_sigma:g} grey levels, seed {r.seed} |",
        f"| video | {video}: {c.codec}" + (f" crf {c.crf} preset {c.preset}" if c.codec in ("libx264", "libx265")
                                         else "") + f", {c.pix_fmt} |",
        f"| tracker | {r.measure.tracks[0].settings.get('method', '?')}, template of "
        f"{r.measure.tracks[0].settings.get('template_frames_averaged', '?')} frames, prefilter σ "
        f"{_g(r.measure.tracks[0].settings.get('prefilter_sigma_px', float('nan')), 3)} px |",
        f"| time | render + encode {r.timing_s['render_encode_s']:.1f} s, decode + track "
        f"{r.timing_s['decode_track_s']:.1f} s, analysis {r.timing_s['analysis_s']:.1f} s |",
        "",
        "## Files",
        "",
        f"* `{video}`: the recording; `ground_truth.csv`: the true trajectory in the schema of `targets.csv`",
        "* `points.csv`, `targets.csv`, `run.json`: the outputs of `optivib track`",
        "* `displacement.png`: measured and true dy with the ±2σ band, and the error",
        "* `spectrum.png`: spectrum of dy after the stop with the peaks; `demo.json`: these numbers",
        "",
        "## Reproduce",
        "",
        "```sh",
        f"optivib demo -o {r.outdir} --seed {r.seed}"
        + (f" --duration {c.duration_s:g}" if c.duration_s != DemoConfig.duration_s else "")
        + (f" --crf {c.crf}" if c.crf != DemoConfig.crf else "")
        + (f" --codec {c.codec}" if c.codec != DemoConfig.codec else ""),
        "# or the measurement alone, from the video (in the demo folder):",
        f"optivib track {video} --board {c.board_size[0]}x{c.board_size[1]} --scale {c.mm_per_px:g} -o retrack",
        "```",
        "",
        "```python",
        "from optivib.evaluate import compare_to_truth",
        "from optivib.signal import amplitude_spectrum, find_peaks, load_series",
        'print(compare_to_truth("targets.csv", "ground_truth.csv", unit="mm").to_markdown())',
        's = load_series("targets.csv", "dy_mm")',
        f"free = s.values[s.t_s >= {c.motion_stop_s:g}]",
        f"print(find_peaks(amplitude_spectrum(free, s.fs_hz), f_min_hz={c.band_hz[0]:g}, "
        f"f_max_hz={c.band_hz[1]:g}).f_hz)",
        "```",
        "",
    ]
    return "\n".join(lines)


def _num(v: float, fmt: str) -> str:
    return "not found" if not math.isfinite(float(v)) else format(float(v), fmt)


def _plain(v):
    """JSON-ready copy: arrays to lists, numpy scalars to Python, NaN/inf to None, paths to str."""
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [_plain(x) for x in (v.tolist() if isinstance(v, np.ndarray) else v)]
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(float(v)) else None
    if isinstance(v, Path):
        return str(v)
    return v


def _json_record(r: DemoResult) -> dict:
    from ..io._tables import versions

    def cmp(c):
        return {k: getattr(c, k) for k in ("unit", "reference_frame", "n_valid", "fraction_valid", "bias", "rms",
                                           "rms_about_mean", "max_abs", "sigma_honesty", "median_sigma")} | {
            "n_frames": c.n_frames}

    return _plain({
        "command": "demo",
        "seed": r.seed,
        "config": dataclasses.asdict(r.config),
        "errors_mm": cmp(r.comparison_mm),
        "errors_px": cmp(r.comparison_px),
        "crlb_px": r.crlb_px,
        "crlb_window_px": r.crlb_window_px,
        "modes": [{"f_hz": float(f), "zeta": float(z), "detected_f_hz": float(fm)}
                  for (f, z), fm in zip(r.config.modes, r.matched_f_hz)],
        "peaks": {"f_hz": r.peaks.f_hz, "amplitude_mm": r.peaks.amplitude, "df_hz": r.spectrum.df_hz,
                  "n_samples": r.spectrum.n_samples, "from_s": r.config.motion_stop_s},
        "true_signal_peaks_f_hz": r.true_peaks.f_hz,
        "timing_s": r.timing_s,
        "sensors": None if r.sensors is None else {
            "offset_s": r.sensors.offset_s, "sigma_offset_s": r.sensors.sigma_offset_s,
            "true_offset_s": r.sensors.true_offset_s,
            "camera_minus_reference_mm": {k: getattr(r.sensors.comparison, k)
                                          for k in ("n", "mean", "rms", "std", "max_abs", "correlation")},
            "errors_vs_truth_mm": r.sensors.errors_mm, "imu_vibration_errors_mm": r.sensors.vib_errors_mm,
            "fused_sigma_honesty": r.sensors.fused_sigma_honesty, "fusion_nis_mean": r.sensors.nis_mean},
        "pose": None if r.pose is None else {
            "icp_rms_m": {k: f.rms_m for k, f in r.pose[1].icp_fits.items()},
            "lever_m": r.pose[1].lever.l_m, "variance_ratio": r.pose[1].variance_ratio,
            "rms_both_available": {k: e.rms for k, e in r.pose[1].errors_both.items()},
            "transitions": r.pose[1].fused.transitions},
        "files": {k: v.name for k, v in r.files.items()},
        "versions": versions(),
    })
