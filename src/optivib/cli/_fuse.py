"""``optivib fuse``: confidence-weighted fusion of redundant 6-DOF pose sources with the fallback
logic of Mäkinen et al. (Fig. 4), and their errors against a reference (thin wrapper over
:func:`optivib.pose.read_trajectory`, :func:`optivib.pose.align_trajectories`,
:func:`optivib.pose.weights_from_reference` / :func:`~optivib.pose.weights_from_covariance`,
:func:`optivib.pose.fuse` and :func:`optivib.pose.pose_errors`)."""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import json
import logging
import math
import re

import click

from .._errors import OptivibError

logger = logging.getLogger(__name__)

#: optivib.pose._formats.FORMATS, spelled out: the CLI imports no NumPy/SciPy before a command runs
FORMATS = ("auto", "tum", "kitti", "motive", "csv", "euroc")
#: fused.csv columns before the per-source ``used_<name>`` columns
FUSED_COLUMNS = ("t_s", "x_m", "y_m", "z_m", "qx", "qy", "qz", "qw", "state", "sigma_x_m", "sigma_y_m",
                 "sigma_z_m", "sigma_rx_rad", "sigma_ry_rad", "sigma_rz_rad")
OUTPUTS = ("fused.csv", "errors.md", "errors.json", "transitions.csv", "trajectories.png", "dof.png")


def _nonneg_time(ctx, param, value):
    if value is not None and not (value >= 0):  # inf allowed (no limit), NaN and negatives not
        raise OptivibError(f"{param.opts[0]} {value:g}: expected a time >= 0 in s")
    return value


def _rpe_delta(ctx, param, value):
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)\s*(frames|s|m)\s*", value or "")
    if not m or not float(m.group(1)) > 0:
        raise OptivibError(f"--rpe-delta {value!r}: expected a positive number and a unit, frames, s or m "
                           f"(e.g. 10frames, 1s, 0.5m)")
    return float(m.group(1)), m.group(2)


def _span(traj) -> str:
    t = traj.t_s[traj.valid]
    return f"{t[0]:.6g} to {t[-1]:.6g} s" if t.size else "no valid sample"


def _read_all(paths, reference, fmt):
    from ..pose import read_trajectory

    ref = read_trajectory(reference, format=fmt)
    ref = dataclasses.replace(ref, name=ref.name or "reference")
    sources, seen = [], {ref.name.upper()}
    for k, p in enumerate(paths):
        s = read_trajectory(p, format=fmt)
        name = s.name or f"source{k + 1}"
        base, i = name, 2
        while name.upper() in seen:  # same file stem twice (or as the reference): make it unique
            name, i = f"{base}{i}", i + 1
        seen.add(name.upper())
        sources.append(dataclasses.replace(s, name=name))
    _check_index_times([ref, *sources])
    return sources, ref


def _check_index_times(trajs) -> None:
    """KITTI files without times pair by index: all of them, and all of the same length."""
    by_index = [t for t in trajs if t.meta.get("time_from") == "index"]
    if not by_index:
        return
    names = ", ".join(f"{t.meta.get('path', t.name)} ({t.n} poses)" for t in trajs)
    if len(by_index) != len(trajs) or len({t.n for t in trajs}) != 1:
        raise OptivibError(f"KITTI poses without a times file pair by index, so every file needs as many poses and "
                           f"no times: {names}; give times files (times.txt next to each)")
    logger.warning("no times files: the %d trajectories (%d poses each) are paired by index, t = pose number",
                   len(trajs), trajs[0].n)


def _auto_max_age(sources) -> float:
    """1.5 x the longest median interval between valid samples: a source is unavailable once it has
    missed more than about two samples."""
    import numpy as np

    dts = [float(np.median(np.diff(s.t_s[s.valid]))) for s in sources if s.valid.sum() > 1]
    return 1.5 * max(dts) if dts else math.inf


def _check_overlap(sources, ref):
    tr = ref.t_s[ref.valid]
    if tr.size < 2:
        raise OptivibError(f"reference {ref.name}: {tr.size} valid samples; expected at least 2")
    for s in sources:
        ts = s.t_s[s.valid]
        if not ts.size:
            raise OptivibError(f"source {s.name} ({s.meta.get('path', '')}): no valid sample")
        if not ((ts >= tr[0]) & (ts <= tr[-1])).any():
            raise OptivibError(f"source {s.name} ({_span(s)}) never overlaps the reference {ref.name} "
                               f"({_span(ref)}) in time; check the clocks or the files")


def _evaluate(trajs, ref, association, max_diff, rpe_delta) -> list[dict]:
    """APE and RPE of each trajectory against ``ref`` (:mod:`optivib.pose._ape_rpe`)."""
    from ..pose._ape_rpe import ape, associate, rpe

    out = []
    for t in trajs:
        pairs = associate(t, ref, method=association, max_diff_s=max_diff)
        out.append({"name": t.name, "association": association,
                    "max_diff_s": max_diff if association == "nearest" else None, "pairs": pairs.n,
                    "ape": ape(pairs), "rpe": rpe(pairs, *rpe_delta)})
    return out


def _evaluation_markdown(evaluation, ref_name) -> str:
    if not evaluation:
        return ""
    e0 = evaluation[0]
    how = e0["association"] + (f", max diff {e0['max_diff_s']:g} s" if e0["max_diff_s"] is not None else "")
    d = e0["rpe"]
    lines = [f"## APE and RPE (against {ref_name}; pairs: {how}; RPE over {d['delta']:g} {d['unit']})", "",
             "| trajectory | pairs | APE RMSE mm | APE max mm | APE RMSE deg | RPE pairs | RPE RMSE mm | "
             "RPE RMSE deg |", "|---|---|---|---|---|---|---|---|"]
    for e in evaluation:
        a, r = e["ape"], e["rpe"]
        lines.append(f"| {e['name']} | {e['pairs']} | {1e3 * a['translation_m']['rmse']:.4f} | "
                     f"{1e3 * a['translation_m']['max']:.4f} | {a['rotation_deg']['rmse']:.4f} | "
                     f"{r['translation_m']['n']} | {1e3 * r['translation_m']['rmse']:.4f} | "
                     f"{r['rotation_deg']['rmse']:.4f} |")
    return "\n" + "\n".join(lines) + "\n"


@click.command("fuse", context_settings={"help_option_names": ["-h", "--help"]})
@click.argument("sources", nargs=-1, required=True, metavar="SOURCE...")
@click.option("--reference", "reference", required=True, metavar="REF",
              help="Reference trajectory (e.g. encoders + kinematic model); weights and errors are against it.")
@click.option("--format", "fmt", type=click.Choice(FORMATS), default="auto", show_default=True,
              help="Format of all trajectory files (auto: from the content).")
@click.option("--weights", "weights_from", type=click.Choice(("reference", "covariance")), default="reference",
              show_default=True,
              help="Per-DOF error variances from the errors against the reference over the calibration window "
                   "(as the paper), or from each source's own covariance.")
@click.option("--calibration-window", "window", type=float, nargs=2, default=None, metavar="T0 T1",
              help="Time window for the reference-based variances, s [default: all overlapping samples].")
@click.option("--max-age", "max_age", type=float, default=None, metavar="S", callback=_nonneg_time,
              help="A source whose nearest valid sample is more than S seconds away is unavailable (stale) "
                   "[default: 1.5 x the longest median sample interval of the sources; 'inf' never].")
@click.option("--max-gap", "max_gap", type=float, default=None, metavar="S", callback=_nonneg_time,
              help="A source is unavailable inside gaps between its samples longer than S seconds (dropout) "
                   "[default: --max-age: never interpolate across a missing sample].")
@click.option("--align-frames", is_flag=True,
              help="First map each source into the reference frame (time-matched rigid fit of the positions).")
@click.option("--scale", is_flag=True, help="With --align-frames: also fit a scale (monocular SLAM).")
@click.option("--association", type=click.Choice(("interpolate", "nearest")), default="interpolate",
              show_default=True,
              help="APE/RPE pose pairs: the reference interpolated at each estimate time, or the nearest stamps "
                   "within --max-diff (the common evaluator's convention: published numbers reproduce).")
@click.option("--max-diff", "max_diff", type=float, default=0.01, show_default=True, metavar="S",
              callback=_nonneg_time, help="--association nearest: largest time difference of a pair, s.")
@click.option("--rpe-delta", "rpe_delta", default="1frames", show_default=True, metavar="DELTA[frames|s|m]",
              callback=_rpe_delta, help="RPE over pose pairs this far apart: in frames, seconds or metres of the "
                                        "reference's path (e.g. 10frames, 1s, 0.5m).")
@click.option("-o", "--output", "output", required=True, metavar="OUTDIR", help="Output folder (created if needed).")
def fuse(sources, reference, fmt, weights_from, window, max_age, max_gap, align_frames, scale, association,
         max_diff, rpe_delta, output):
    """Fuse 6-DOF pose sources (confidence-weighted, with fallback); errors against a reference.

    Per sample of the common time base (every time of every source), the
    available sources are combined: all -> FUSED (per-DOF weights
    (1/s_i^2)/sum_j(1/s_j^2); orientations by a weighted mean on SO(3));
    some -> their weighted mean ("A+B"); one -> it ("A_ONLY"); none -> HALT.

    Writes to OUTDIR: fused.csv (t_s, x_m, y_m, z_m, qx, qy, qz, qw, state,
    sigma_x_m .. sigma_rz_rad, used_<source>), errors.md and errors.json (mean,
    max and RMS absolute errors per DOF of each source and the fused pose,
    mm and deg; the weights), transitions.csv (t_s, from_state, to_state),
    trajectories.png and dof.png.

    \b
    Examples:
      optivib fuse slam.txt marker.csv --reference tcp.csv --align-frames -o fused
      optivib fuse a.csv b.csv --reference ref.csv --calibration-window 0 30 --max-age 0.05 -o out
    """
    import numpy as np

    from ..io import atomic_path, atomic_write, ensure_output_dir
    from ..io._csvfile import write_csv_table
    from ..io._tables import package_versions
    from ..pose import (align_trajectories, errors_markdown, fuse as fuse_sources, pose_errors,
                        weights_from_covariance, weights_from_reference)
    from ..report._pose_plots import plot_pose_dof, plot_pose_trajectories

    if scale and not align_frames:
        raise OptivibError("--scale: only used with --align-frames")
    if window is not None and not (all(math.isfinite(v) for v in window) and window[0] < window[1]):
        raise OptivibError(f"--calibration-window {window[0]:g} {window[1]:g}: expected finite T0 < T1 in s")
    if window is not None and weights_from != "reference":
        raise OptivibError("--calibration-window: only used with --weights reference")

    # all computation first: a bad input leaves no output behind
    srcs, ref = _read_all(sources, reference, fmt)
    _check_overlap(srcs, ref)
    alignment = {}
    if align_frames:
        aligned = []
        for s in srcs:
            fit = align_trajectories(s, ref, scale=scale)
            aligned.append(fit.apply_trajectory(s, frame=ref.frame))
            alignment[s.name] = {"method": fit.method, "rms_m": float(fit.rms_m), "max_m": float(fit.max_m),
                                 "n": int(fit.n), "scale": float(fit.scale),
                                 "R": [[float(x) for x in row] for row in fit.R],
                                 "t_m": [float(x) for x in fit.t_m]}
            logger.info("aligned %s to %s: RMS %.4g m over %d samples", s.name, ref.name, fit.rms_m, fit.n)
        srcs = aligned
    if weights_from == "reference":
        weights = weights_from_reference(srcs, ref, window=window)
    else:
        weights = weights_from_covariance(srcs)
    if max_age is None:
        max_age = _auto_max_age(srcs)
        logger.info("--max-age %.6g s (1.5 x the longest median sample interval)", max_age)
    if max_gap is None and not math.isinf(max_age):
        # never interpolate across a missing sample: that would blend in a pose from the far side of a dropout
        max_gap = max_age
    fused = fuse_sources(srcs, weights=weights, max_age_s=None if math.isinf(max_age) else max_age,
                         max_gap_s=None if max_gap is None or math.isinf(max_gap) else max_gap)
    tables = [pose_errors(s, ref) for s in srcs]
    if fused.traj.valid.any():
        tables.append(pose_errors(fused.traj, ref))
    evaluation = _evaluate([*srcs, *([fused.traj] if fused.traj.valid.any() else [])], ref, association, max_diff,
                           rpe_delta)
    fig_traj = plot_pose_trajectories(srcs, ref, fused=fused.traj)
    fig_dof = plot_pose_dof(fused, srcs, ref)

    out = ensure_output_dir(output)
    with contextlib.ExitStack() as stack:
        f = stack.enter_context(atomic_write(out / "fused.csv"))
        tr, sig = fused.traj, fused.sigma
        pose = np.where(tr.valid[:, None], np.c_[tr.position_m, tr.quat_xyzw], np.nan)  # invalid: empty cells
        write_csv_table(f, [*FUSED_COLUMNS, *(f"used_{n}" for n in fused.names)],
                        [tr.t_s, *pose.T, fused.state, *sig.T, *np.asarray(fused.sources_used).T],
                        ["%.9f"] * 8 + ["%s"] + ["%.10g"] * sig.shape[1] + ["%d"] * len(fused.names), missing="")

        f = stack.enter_context(atomic_write(out / "transitions.csv"))
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["t_s", "from_state", "to_state"])
        w.writerows([f"{t:.9f}", a, b] for t, a, b in fused.transitions)

        f = stack.enter_context(atomic_write(out / "errors.md"))
        f.write(f"# Pose errors against {ref.name}\n\n")
        f.write(f"Weights ({weights.method}"
                + (f", calibration window {window[0]:g} to {window[1]:g} s" if window else "") + "):\n\n")
        f.write(weights.to_markdown() + "\n")
        f.write(errors_markdown(tables))
        f.write(_evaluation_markdown(evaluation, ref.name))
        f.write("\nStates: " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in fused.state_fraction().items()) + "\n")

        f = stack.enter_context(atomic_write(out / "errors.json"))
        record = {
            "command": "fuse",
            "sources": [str(p) for p in sources],
            "reference": str(reference),
            "format": fmt,
            "align_frames": align_frames,
            "alignment": alignment or None,
            "max_age_s": None if math.isinf(max_age) else max_age,
            "max_gap_s": None if max_gap is None or math.isinf(max_gap) else max_gap,
            "weights": weights.to_dict(),
            "errors": [t.to_dict() for t in tables],
            "evaluation": evaluation,
            "state_fraction": fused.state_fraction(),
            "n_transitions": len(fused.transitions),
            "units": {"position": "mm", "orientation": "deg (rotation-vector error log(R R_ref^T) components)"},
            "versions": package_versions(("optivib", "numpy", "scipy", "matplotlib")),
        }
        json.dump(record, f, indent=2, allow_nan=False)
        f.write("\n")

        for fig, fname in ((fig_traj, "trajectories.png"), (fig_dof, "dof.png")):
            png = stack.enter_context(atomic_path(out / fname))
            fig.savefig(png, format="png", dpi=120)

    click.echo(errors_markdown(tables).rstrip())
    click.echo(_evaluation_markdown(evaluation, ref.name).rstrip())
    click.echo("states: " + ", ".join(f"{k} {100 * v:.1f} %" for k, v in fused.state_fraction().items()))
    logger.info("wrote %s to %s", ", ".join(OUTPUTS), out)
