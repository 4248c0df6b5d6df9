"""The Starlette application: the dashboard page, the JSON API, the token gate.

The page is one self-contained HTML document (uPlot, the stylesheet and the dashboard's script inlined from
``static/``), so it makes no request but its own API calls; its Content-Security-Policy allows nothing else.
"""

from __future__ import annotations

import base64
import hashlib
import hmac
import math
import re
import sqlite3
from importlib import resources

from starlette.applications import Starlette
from starlette.datastructures import Headers, QueryParams
from starlette.requests import Request
from starlette.responses import HTMLResponse, JSONResponse, PlainTextResponse
from starlette.routing import Route

from ..monitor import Store
from ._queries import ApiError, StoreReader

__all__ = ["make_app"]

_MAX_LIMIT = 50_000
_MAX_SQL_INT = 2**63 - 1
_SECURITY_HEADERS = [(b"x-content-type-options", b"nosniff"), (b"referrer-policy", b"no-referrer"),
                     (b"x-frame-options", b"DENY"), (b"cache-control", b"no-store")]


def make_app(store: Store, *, token: str | None = None):
    """The dashboard and API of an open, read-only store.

    Parameters
    ----------
    store : Store
        Opened with ``readonly=True``; the caller closes it after the server stopped.
    token : str, optional
        When given, every request must carry it: ``Authorization: Bearer <token>`` or ``?token=<token>``
        (else 401).

    Returns
    -------
    ASGI application
        Starlette's routes behind the token gate: ``/`` (the page) and ``/api/runs``, ``/api/targets``,
        ``/api/samples``, ``/api/peaks``, ``/api/alarms``, ``/api/events`` (JSON; a refused request is
        ``{"error": "..."}`` with status 400 or 404).
    """
    reader = StoreReader(store)
    page, csp = _page()

    def index(request: Request) -> HTMLResponse:
        return HTMLResponse(page, headers={"content-security-policy": csp})

    routes = [Route("/", index, methods=["GET"])]
    for name, params, answer in (
            ("runs", (), lambda p: reader.runs()),
            ("targets", ("run",), lambda p: reader.targets(_run(p))),
            ("samples", ("run", "target", "since", "limit"),
             lambda p: reader.samples(_run(p), _target(p), _since(p), _int(p, "limit", 5000, 1, _MAX_LIMIT))),
            ("peaks", ("run", "target"), lambda p: reader.peaks(_run(p), _target(p))),
            ("alarms", ("run", "after", "limit"),
             lambda p: reader.alarms(_run(p), _int(p, "after", 0, 0), _int(p, "limit", 1000, 1, _MAX_LIMIT))),
            ("events", ("run", "after", "limit"),
             lambda p: reader.events(_run(p), _int(p, "after", 0, 0), _int(p, "limit", 1000, 1, _MAX_LIMIT))),
    ):
        routes.append(Route(f"/api/{name}", _endpoint(params, answer), methods=["GET"]))
    app = Starlette(routes=routes, exception_handlers={404: _not_found, 405: _not_found})
    return _Guard(app, token)


def _endpoint(allowed: tuple[str, ...], answer):
    def endpoint(request: Request) -> JSONResponse:  # a plain function: Starlette runs it in a worker thread
        try:
            return JSONResponse(answer(_params(request.query_params, allowed)))
        except ApiError as exc:
            return JSONResponse({"error": exc.message}, status_code=exc.status)
        except sqlite3.Error as exc:
            return JSONResponse({"error": f"store: cannot read ({exc}); try again"}, status_code=503)

    return endpoint


async def _not_found(request: Request, exc) -> JSONResponse:
    return JSONResponse({"error": f"{exc.status_code} {exc.detail}: the routes are / and /api/runs, "
                                  "/api/targets, /api/samples, /api/peaks, /api/alarms, /api/events"},
                        status_code=exc.status_code)


# -- parameters ---------------------------------------------------------------------------------------

def _echo(value: str) -> str:
    return repr(value if len(value) <= 40 else value[:40] + "...")


def _params(query: QueryParams, allowed: tuple[str, ...]) -> dict[str, str]:
    out: dict[str, str] = {}
    for key, value in query.multi_items():
        if key == "token":
            continue
        if key not in allowed:
            raise ApiError(400, f"{_echo(key)}: unknown parameter (expected {', '.join(allowed) or 'none'})")
        if key in out:
            raise ApiError(400, f"{key}: given more than once")
        out[key] = value
    return out


def _int(p: dict, name: str, default: int, lo: int, hi: int = _MAX_SQL_INT) -> int:
    value = p.get(name)
    if value is None:
        return default
    if not re.fullmatch(r"[0-9]{1,19}", value) or not lo <= int(value) <= hi:
        span = f">= {lo}" if hi == _MAX_SQL_INT else f"in [{lo}, {hi}]"
        raise ApiError(400, f"{name} {_echo(value)}: expected an integer {span}")
    return int(value)


def _run(p: dict) -> int | None:
    value = p.get("run")
    if value is None or value == "latest":
        return None
    if not re.fullmatch(r"[0-9]{1,19}", value) or not 1 <= int(value) <= _MAX_SQL_INT:
        raise ApiError(400, f"run {_echo(value)}: expected a run id (a positive integer) or 'latest'")
    return int(value)


def _target(p: dict) -> str:
    value = p.get("target")
    if value is None:
        raise ApiError(400, "target: required (a target name, as /api/targets lists them)")
    if not 0 < len(value) <= 200:
        raise ApiError(400, f"target {_echo(value)}: expected a target name of 1 to 200 characters")
    return value


def _since(p: dict) -> float | None:
    value = p.get("since")
    if value is None:
        return None
    try:
        since = float(value)
    except ValueError:
        since = math.nan
    if not math.isfinite(since):
        raise ApiError(400, f"since {_echo(value)}: expected a time t_s, s (a finite number)")
    return since


# -- the page -----------------------------------------------------------------------------------------

def _page() -> tuple[str, str]:
    """The page with its style and script inlined, and the Content-Security-Policy that admits just those."""
    static = resources.files("optivib.serve").joinpath("static")

    def read(name: str) -> str:
        return static.joinpath(name).read_text(encoding="utf-8")

    style = read("uPlot.min.css") + "\n" + read("dashboard.css")
    script = read("uPlot.iife.min.js") + "\n" + read("dashboard.js")
    if "</style" in style or "</script" in script:  # a packaging mistake: the page would break
        raise RuntimeError("optivib.serve: a static file would end its inline <style> or <script>")
    page = (read("index.html").replace("{{UPLOT_LICENSE}}", read("uPlot.LICENSE").strip())
            .replace("{{STYLE}}", style).replace("{{SCRIPT}}", script))

    def digest(text: str) -> str:
        return "'sha256-" + base64.b64encode(hashlib.sha256(text.encode("utf-8")).digest()).decode() + "'"

    csp = (f"default-src 'none'; script-src {digest(script)}; style-src {digest(style)}; connect-src 'self'; "
           "img-src data:; base-uri 'none'; form-action 'none'; frame-ancestors 'none'")
    return page, csp


# -- the gate -----------------------------------------------------------------------------------------

class _Guard:
    """ASGI middleware: the token check (when a token is set) and the security headers of every response."""

    def __init__(self, app, token: str | None):
        self.app = app
        self.token = None if token is None else token.encode("utf-8")

    def _authorised(self, scope) -> bool:
        if self.token is None:
            return True
        auth = Headers(scope=scope).get("authorization", "")
        given = auth[7:] if auth[:7].lower() == "bearer " else QueryParams(scope["query_string"]).get("token", "")
        return hmac.compare_digest(given.encode("utf-8"), self.token)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return

        async def send_with_headers(message):
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", []), *_SECURITY_HEADERS]}
            await send(message)

        if self._authorised(scope):
            await self.app(scope, receive, send_with_headers)
            return
        if scope["path"].startswith("/api/"):
            response = JSONResponse({"error": "unauthorized: send the token as 'Authorization: Bearer <token>'"},
                                    status_code=401, headers={"www-authenticate": "Bearer"})
        else:
            response = PlainTextResponse("401 unauthorized: open the dashboard as /?token=<token>\n",
                                         status_code=401, headers={"www-authenticate": "Bearer"})
        await response(scope, receive, send_with_headers)
