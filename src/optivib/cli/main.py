"""The ``optivib`` command group.

Each subcommand lives in its own module ``optivib.cli._<name>`` and is imported
only when it is run, so ``optivib --help`` stays fast and heavy libraries
(OpenCV, PyAV, matplotlib) load only for the commands that need them.

Errors: an :class:`optivib.OptivibError` (bad input) is printed as one line
``optivib <command>: error: <message>`` on stderr with exit status 1.  Any
other exception is a bug: one line, exit status 3, traceback only with ``-v``.
The exit statuses are the ``EXIT_*`` constants below.
"""

from __future__ import annotations

import importlib
import logging
import sys

import click

from .. import __version__
from .._errors import OptivibError

#: exit statuses: success; bad input (one line, nothing written); a usage error (click's: unknown option,
#: missing argument); an internal error (a bug); finished, but the results are incomplete (the input was
#: truncated, or recordings of a batch failed): the outputs hold what could be done and say so
EXIT_OK, EXIT_BAD_INPUT, EXIT_USAGE, EXIT_INTERNAL, EXIT_INCOMPLETE = 0, 1, 2, 3, 4

#: subcommand name -> (module, attribute, one-line help)
COMMANDS: dict[str, tuple[str, str, str]] = {
    "calibrate": ("optivib.cli._calibrate", "calibrate", "Calibrate a camera from checkerboard images (Zhang)."),
    "calibrate-angular": ("optivib.cli._calibrate_angular", "calibrate_angular", "Angular resolution of a telescope camera from known telescope rotations."),
    "batch": ("optivib.cli._batch", "batch", "Track a campaign of recordings (a YAML manifest) into one folder each and a summary table."),
    "track": ("optivib.cli._track", "track", "Track a marker in a video; write points.csv, targets.csv, run.json."),
    "monitor": ("optivib.cli._monitor", "monitor", "Monitor a live source (stream, camera folder, device, file) into a SQLite store, with alarms."),
    "serve": ("optivib.cli._serve", "serve", "Serve a read-only web dashboard and JSON API of a monitoring store."),
    "report": ("optivib.cli._report", "report", "One self-contained HTML report of a run folder (figures embedded)."),
    "spectrum": ("optivib.cli._spectrum", "spectrum", "Amplitude spectrum and dominant peaks of a displacement column."),
    "demo": ("optivib.cli._demo", "demo", "Render, track and report a synthetic vibrating-boom recording."),
    "station": ("optivib.cli._station", "station", "Record total-station angles, distance and tilt (GeoCOM); run a simulator."),
    "plan": ("optivib.cli._plan", "plan", "Predict the precision of a circular target; recommend its size."),
    "imu": ("optivib.cli._imu", "imu", "Vibration displacement from an accelerometer (band-pass, frequency-domain double integration)."),
    "compare": ("optivib.cli._compare", "compare", "Compare a vision measurement with a reference: align, residual statistics, plots."),
    "fuse-imu": ("optivib.cli._fuse_imu", "fuse_imu", "Fuse vision displacement with an accelerometer (Kalman filter + RTS smoother)."),
    "kinematics": ("optivib.cli._kinematics", "kinematics", "TCP pose from joint encoders (D-H forward kinematics)."),
    "reference": ("optivib.cli._reference", "reference", "Reference TCP: encoders + kinematic model + IMU vibration."),
    "fuse": ("optivib.cli._fuse", "fuse", "Fuse 6-DOF pose sources (confidence-weighted, with fallback); errors against a reference."),
    "pose": ("optivib.cli._pose", "pose", "6-DOF marker pose per frame (PnP, flip resolved, covariance)."),
}


class _LazyGroup(click.Group):
    def list_commands(self, ctx):
        return sorted(COMMANDS)

    def get_command(self, ctx, name):
        if name not in COMMANDS:
            return None
        module, attr, _ = COMMANDS[name]
        return getattr(importlib.import_module(module), attr)

    def format_commands(self, ctx, formatter):
        rows = [(name, COMMANDS[name][2]) for name in self.list_commands(ctx)]
        with formatter.section("Commands"):
            formatter.write_dl(rows)


def _configure_logging(verbose: int, quiet: int) -> None:
    """Warnings by default; -v info, -vv debug; -q keeps the warnings (it hides the progress bar and the
    summary lines), -qq shows errors only."""
    level = logging.WARNING + 10 * (max(quiet - 1, 0) - verbose)
    level = max(logging.DEBUG, min(logging.CRITICAL, level))
    root = logging.getLogger("optivib")
    root.handlers.clear()
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
    root.addHandler(handler)
    root.setLevel(level)


@click.group(cls=_LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, "--version", prog_name="optivib")
@click.option("-v", "--verbose", count=True, help="More log output: -v info messages, -vv debug logs.")
@click.option("-q", "--quiet", count=True,
              help="Less output: -q hides the progress bar and the summary lines (warnings still shown), "
                   "-qq also the warnings.")
@click.pass_context
def cli(ctx: click.Context, verbose: int, quiet: int) -> None:
    """optivib: vibration and displacement of structures and machines from video."""
    ctx.ensure_object(dict)
    ctx.obj["verbose"] = verbose
    ctx.obj["quiet"] = quiet
    _configure_logging(verbose, quiet)


def main(argv: list[str] | None = None) -> int:
    """Console-script entry point; returns the exit status."""
    args = sys.argv[1:] if argv is None else list(argv)
    verbose = any(a in ("-v", "--verbose") or (a.startswith("-v") and set(a[1:]) == {"v"}) for a in args)
    try:
        rv = cli.main(args=args, prog_name="optivib", standalone_mode=False)
        if isinstance(rv, int) and not isinstance(rv, bool):  # ctx.exit(code) inside a command
            return rv
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except click.ClickException as exc:
        exc.show()
        return exc.exit_code
    except click.exceptions.Abort:
        click.echo("optivib: aborted", err=True)
        return 130
    except OptivibError as exc:
        click.echo(f"optivib {_command_name(args)}error: {exc}", err=True)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        click.echo("optivib: interrupted", err=True)
        return 130
    except Exception as exc:  # a bug, not bad input: still one line unless -v
        if verbose:
            raise
        msg = str(exc).splitlines()[0] if str(exc) else ""
        click.echo(f"optivib {_command_name(args)}internal error: {type(exc).__name__}: {msg} "
                   "(run with -v for the traceback)", err=True)
        return EXIT_INTERNAL
    return EXIT_OK


def _command_name(args: list[str]) -> str:
    for a in args:
        if a in COMMANDS:
            return a + ": "
    return ""


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
