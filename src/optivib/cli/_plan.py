"""``optivib plan``: predicted precision of a circular target, and the smallest target that reaches a goal."""

from __future__ import annotations

import json

import click

from .._errors import OptivibError


@click.command("plan", context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--distance", "distance_m", type=float, required=True, metavar="M", help="Distance to the target, m.")
@click.option("--target-diameter", "diameter_mm", type=float, metavar="MM", help="Diameter of the printed disc, mm.")
@click.option("--angular-resolution", "arcsec_per_px", type=float, required=True, metavar="ARCSEC_PER_PX",
              help="Angular size of one pixel (optivib calibrate-angular).")
@click.option("--noise", "noise_sigma", type=float, default=2.0, show_default=True, metavar="GREY",
              help="Image noise, standard deviation in grey levels.")
@click.option("--contrast", type=float, default=150.0, show_default=True, metavar="GREY",
              help="Grey-level difference between plate and disc.")
@click.option("--blur", "blur_sigma_px", type=float, default=0.8, show_default=True, metavar="PX",
              help="Optics blur (Gaussian sigma), px.")
@click.option("--frames", "n_frames", type=int, default=100, show_default=True, metavar="N",
              help="Frames averaged for a static measurement.")
@click.option("--turbulence", "turbulence_arcsec", type=float, default=0.0, show_default=True, metavar="ARCSEC",
              help="Random per-frame image motion from the air, arcsec (not in the image model).")
@click.option("--monte-carlo", type=int, default=0, show_default=True, metavar="N",
              help="Also run the detector on N rendered noisy frames.")
@click.option("--required", "required_mm", type=float, metavar="MM",
              help="Recommend the smallest target whose precision reaches this (single frame, or --averaged).")
@click.option("--averaged", is_flag=True, help="--required applies to the mean of --frames frames.")
@click.option("--plot", "plot_path", metavar="PNG", help="Precision against distance per target size (paper Fig. 7).")
@click.option("--json", "json_path", metavar="FILE", help="Write the prediction as JSON.")
def plan(distance_m, diameter_mm, arcsec_per_px, noise_sigma, contrast, blur_sigma_px, n_frames, turbulence_arcsec,
         monte_carlo, required_mm, averaged, plot_path, json_path):
    """Predict single-frame and N-frame-averaged precision (arcsec, mm) of a circular target.

    The bound comes from an exactly rendered image of the target and the noise
    model (Cramer-Rao); with --required the smallest target diameter that
    reaches the precision is recommended.

    \b
    Example:
      optivib plan --distance 31.4 --target-diameter 10 --angular-resolution 1.963 --required 0.05
    """
    from ..evaluate._plan import plan_precision, recommend_diameter
    from ..io import atomic_write
    from ..io._tables import to_jsonable, versions
    from .options import check_output_file, make_output_file_folder

    if diameter_mm is None and required_mm is None:
        raise OptivibError("give --target-diameter MM, --required MM, or both")
    if averaged and required_mm is None:
        raise OptivibError("--averaged needs --required MM")
    if json_path is not None:
        json_path = check_output_file(json_path, "--json")
    if plot_path is not None:
        plot_path = check_output_file(plot_path, "--plot")
    model = dict(noise_sigma=noise_sigma, contrast=contrast, blur_sigma_px=blur_sigma_px, n_frames=n_frames,
                 turbulence_arcsec=turbulence_arcsec)
    plans = []
    if diameter_mm is not None:
        plans.append(plan_precision(distance_m, diameter_mm, arcsec_per_px, monte_carlo=monte_carlo, **model))
    rec = None
    if required_mm is not None:
        rec = recommend_diameter(required_mm, distance_m, arcsec_per_px, averaged=averaged, **model)
    click.echo(f"{'diameter_mm':>11} {'diameter_px':>11} {'crlb_px':>9} {'single_arcsec':>13} {'single_mm':>10} "
               f"{'mean' + str(n_frames) + '_arcsec':>14} {'mean' + str(n_frames) + '_mm':>11}")
    for p in plans + ([rec] if rec is not None else []):
        click.echo(f"{p.target_diameter_mm:>11.3g} {p.diameter_px:>11.1f} {p.crlb_px:>9.3g} {p.single_arcsec:>13.3g} "
                   f"{p.single_mm:>10.3g} {p.averaged_arcsec:>14.3g} {p.averaged_mm:>11.3g}"
                   + ("" if p.detectable else "  (below the detectable size)"))
        if p.monte_carlo_px is not None:
            click.echo(f"{'':>11} detector scatter over {monte_carlo} rendered frames: {p.monte_carlo_px:.3g} px "
                       f"(bound {p.crlb_px:.3g} px)")
    if required_mm is not None:
        which = f"the mean of {n_frames} frames" if averaged else "a single frame"
        if rec is None:
            click.echo(f"no target up to 1 m reaches {required_mm:g} mm in {which} at {distance_m:g} m "
                       f"(turbulence {turbulence_arcsec:g}\" sets a floor)")
        else:
            import math

            click.echo(f"smallest target reaching {required_mm:g} mm in {which} at {distance_m:g} m: "
                       f"{rec.target_diameter_mm:.3g} mm (print {math.ceil(rec.target_diameter_mm):g} mm)")
    if plot_path is not None:
        import numpy as np

        from ..report._plan_plots import plot_plan, precision_curves

        dias = sorted({1.0, 2.0, 5.0, 10.0, 15.0, 20.0} | {p.target_diameter_mm for p in plans}
                      | ({round(rec.target_diameter_mm, 1)} if rec is not None else set()))
        dist = np.linspace(max(distance_m * 0.1, 1.0), distance_m * 2.0, 40)
        curves = precision_curves(dias, dist, arcsec_per_px, **model)
        shown = plans + ([rec] if rec is not None else [])
        title = (f"{arcsec_per_px:g}\"/px, noise {noise_sigma:g}, contrast {contrast:g}, "
                 f"blur {blur_sigma_px:g} px, turbulence {turbulence_arcsec:g}\"")
        plot_plan(shown, curves, make_output_file_folder(plot_path), title=title)
    if json_path is not None:
        record = {"command": "plan", "plans": [p.__dict__ for p in plans],
                  "required_mm": required_mm, "averaged": averaged,
                  "recommended": None if rec is None else rec.__dict__, "versions": versions()}
        with atomic_write(make_output_file_folder(json_path)) as f:
            json.dump(to_jsonable(record), f, indent=2)
            f.write("\n")
