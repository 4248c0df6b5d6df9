"""Run the dashboard with uvicorn: checks first (host, token, store, port), then serve until Ctrl-C or SIGTERM."""

from __future__ import annotations

import contextlib
import re
import signal
import socket
import threading

import uvicorn

from .._errors import OptivibError
from ..monitor import Store
from ._app import make_app

__all__ = ["serve", "LOOPBACK_HOSTS"]

#: the hosts a dashboard may listen on without a token: this machine only
LOOPBACK_HOSTS = frozenset({"127.0.0.1", "localhost", "::1"})


def serve(store_path, *, host: str = "127.0.0.1", port: int = 8050, token: str | None = None,
          announce=print) -> None:
    """Serve the read-only dashboard and JSON API of a monitoring store until Ctrl-C or SIGTERM.

    Parameters
    ----------
    store_path : path
        An ``optivib monitor`` store; opened read-only (it may be being written).
    host : str
        Address to listen on; other than :data:`LOOPBACK_HOSTS` it requires ``token``.
    port : int
        TCP port; 0 picks a free one.
    token : str, optional
        Every request must carry it (``Authorization: Bearer <token>`` or ``?token=``): at least 16
        printable ASCII characters, no spaces.
    announce : callable
        Given the line ``serving http://HOST:PORT/`` once the socket listens (with the actual port).

    Raises
    ------
    OptivibError
        A non-loopback host without a token, a bad token, a missing or non-store file, a port in use:
        before anything listens.
    """
    if host not in LOOPBACK_HOSTS and token is None:
        raise OptivibError(f"--host {host}: a dashboard reachable from other machines requires a token "
                           "(--token-env NAME)")
    if token is not None and not re.fullmatch(r"[\x21-\x7e]{16,}", token):
        raise OptivibError("token: expected at least 16 printable ASCII characters without spaces "
                           "(e.g. python -c 'import secrets; print(secrets.token_urlsafe(24))')")
    store = Store(store_path, readonly=True)
    try:
        sock = _listen(host, port)
        with contextlib.closing(sock):
            config = uvicorn.Config(make_app(store, token=token), log_config=None, log_level="warning",
                                    access_log=False, lifespan="off", ws="none", server_header=False,
                                    timeout_graceful_shutdown=2)
            bound = sock.getsockname()
            name = f"[{bound[0]}]" if sock.family == socket.AF_INET6 else bound[0]
            announce(f"serving http://{name}:{bound[1]}/")
            _Server(config).run(sockets=[sock])
    finally:
        store.close()


def _listen(host: str, port: int) -> socket.socket:
    try:
        family, kind, proto, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM,
                                                             flags=socket.AI_PASSIVE)[0]
    except socket.gaierror as exc:
        raise OptivibError(f"--host {host}: not an address of this machine ({exc.strerror})") from None
    sock = socket.socket(family, kind, proto)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        sock.bind(address)
        sock.listen(128)  # connections made from now on wait for the server, none is refused
    except OSError as exc:
        sock.close()
        raise OptivibError(f"--host {host} --port {port}: cannot listen ({exc.strerror})") from None
    return sock


class _Server(uvicorn.Server):
    """uvicorn's server, stopped by Ctrl-C or SIGTERM without raising the signal again afterwards: the
    command then ends normally (status 0) instead of as interrupted."""

    @contextlib.contextmanager
    def capture_signals(self):
        if threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = {s: signal.signal(s, self.handle_exit) for s in (signal.SIGINT, signal.SIGTERM)}
        try:
            yield
        finally:
            for s, handler in previous.items():
                signal.signal(s, handler)
