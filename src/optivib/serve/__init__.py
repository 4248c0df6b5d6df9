"""A read-only web dashboard and JSON API over a monitoring store (``optivib serve``).

:func:`serve` runs it (uvicorn; 127.0.0.1 unless a token guards it), :func:`make_app` is the ASGI
application (Starlette): the page ``/``, self-contained (uPlot and the script inlined, no external
request), polls the API ``/api/runs``, ``/api/targets``, ``/api/samples``, ``/api/peaks``,
``/api/alarms`` and ``/api/events``, which read the store in short read-only transactions, so the
``optivib monitor`` writing it is never blocked.
"""

from __future__ import annotations

from ._app import make_app
from ._queries import SAMPLE_FIELDS, StoreReader
from ._server import LOOPBACK_HOSTS, serve

__all__ = ["serve", "make_app", "StoreReader", "SAMPLE_FIELDS", "LOOPBACK_HOSTS"]
