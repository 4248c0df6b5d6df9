"""Figures and reports of the measurement pipeline."""

from ._angular_plots import angular_figure, plot_angular_calibration
from ._calib_plots import plot_per_view_errors
from ._demo import DemoConfig, DemoResult, run_demo
from ._displacement_plots import plot_displacement
from ._html import write_report
from ._plan_plots import plot_plan, precision_curves
from ._spectrum_plots import plot_decay, plot_spectrum

__all__ = ["angular_figure", "plot_angular_calibration", "plot_per_view_errors", "plot_spectrum", "plot_decay",
           "plot_plan", "precision_curves", "DemoConfig", "DemoResult", "plot_displacement", "run_demo",
           "write_report"]
