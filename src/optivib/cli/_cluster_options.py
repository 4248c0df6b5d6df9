"""``--workers N`` / ``--scheduler ADDRESS``: the Dask cluster a command runs on (:mod:`optivib.scaleout`)."""

from __future__ import annotations

import contextlib

import click

from .._errors import OptivibError


def cluster_options(f):
    """Add ``--workers`` and ``--scheduler`` to a click command (keyword arguments ``workers``, ``scheduler``)."""
    f = click.option("--scheduler", metavar="ADDRESS", default=None,
                     help="Run on an existing Dask scheduler, e.g. tcp://10.0.0.5:8786 (started by dask-jobqueue "
                          "on SLURM, dask-kubernetes, or `dask scheduler`); its dashboard link is printed.")(f)
    f = click.option("--workers", type=click.IntRange(min=1), default=None, metavar="N",
                     help="Run on a local Dask cluster of N worker processes (127.0.0.1 only); its dashboard "
                          "link is printed.")(f)
    return f


def cluster_for(ctx: click.Context, workers: int | None, scheduler: str | None):
    """The :class:`distributed.Client` to use (a context manager), or None without ``--workers``/``--scheduler``."""
    if workers is None and scheduler is None:
        return contextlib.nullcontext(None)
    if workers is not None and scheduler is not None:
        raise OptivibError("--workers and --scheduler: give one of them, not both")
    from ..scaleout import open_cluster

    quiet = (ctx.obj or {}).get("quiet", 0)

    def dashboard(link):
        if not quiet:
            click.echo(f"Dask dashboard: {link}", err=True)

    return open_cluster(workers=workers, scheduler=scheduler, on_dashboard=dashboard)
