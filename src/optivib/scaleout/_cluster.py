"""A Dask cluster to work on: a local one of N worker processes, or an existing scheduler."""

from __future__ import annotations

import contextlib
import logging
from typing import Callable, Iterator

from .._errors import OptivibError

log = logging.getLogger(__name__)

#: how long a scheduler given by address may take to answer, s
CONNECT_TIMEOUT_S = 10.0


def _distributed():
    try:
        import distributed
    except ImportError:
        raise OptivibError("--workers/--scheduler need Dask's distributed: pip install 'optivib[cluster]'") from None
    return distributed


@contextlib.contextmanager
def open_cluster(workers: int | None = None, scheduler: str | None = None, *,
                 on_dashboard: Callable[[str], None] | None = None,
                 timeout_s: float | None = None) -> Iterator:
    """A :class:`distributed.Client`: of a :class:`distributed.LocalCluster` of ``workers`` processes
    (one thread each, listening on 127.0.0.1 only), or of the scheduler at ``scheduler`` (waiting
    ``timeout_s``, default :data:`CONNECT_TIMEOUT_S`, for it to answer).

    ``on_dashboard(link)`` is called with the address of the cluster's dashboard.  A cluster started
    here is closed on exit; an existing scheduler is left running.

    Raises
    ------
    OptivibError
        Both or neither of ``workers`` and ``scheduler``, a worker count below 1, distributed not
        installed, or no scheduler answering at ``scheduler`` within ``timeout_s``.
    """
    if (workers is None) == (scheduler is None):
        raise OptivibError("give either --workers N or --scheduler ADDRESS")
    dist = _distributed()
    timeout_s = CONNECT_TIMEOUT_S if timeout_s is None else float(timeout_s)
    cluster = None
    if scheduler is not None:
        try:
            client = dist.Client(scheduler, timeout=f"{timeout_s}s", set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            reason = " ".join(str(exc).split())[:200] or type(exc).__name__
            raise OptivibError(f"--scheduler {scheduler}: no Dask scheduler answered within {timeout_s:g} s "
                               f"({reason})") from None
    else:
        if int(workers) < 1:
            raise OptivibError(f"--workers: expected at least 1 worker, got {workers}")
        import dask

        # Dask's nannies set MALLOC_TRIM_THRESHOLD_ in their workers, which turns off glibc's adaptive mmap
        # threshold: every frame buffer (2 MB at 1080p) is then a fresh mmap, zeroed page by page, and a
        # worker tracks ~20 % fewer frames per second.  Unset here (Dask's documented way: None)
        with dask.config.set({"distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None}):
            cluster = dist.LocalCluster(n_workers=int(workers), threads_per_worker=1, processes=True,
                                        host="127.0.0.1", dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR)
        try:
            client = dist.Client(cluster, set_as_default=False)
        except BaseException:
            cluster.close()
            raise
    try:
        link = client.dashboard_link
        if on_dashboard is not None and link:
            on_dashboard(link)
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def n_workers(client) -> int:
    """Workers the scheduler has now (at least 1: tasks wait for the first one)."""
    return max(1, len(client.nthreads()))
