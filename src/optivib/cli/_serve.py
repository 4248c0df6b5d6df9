"""``optivib serve``: a thin wrapper over :func:`optivib.serve.serve`."""

from __future__ import annotations

import click

from .._errors import OptivibError


@click.command("serve")
@click.argument("store_path", metavar="STORE.SQLITE", type=click.Path())
@click.option("--port", type=click.IntRange(0, 65535), default=8050, show_default=True,
              help="TCP port; 0 picks a free one (the line 'serving http://HOST:PORT/' says which).")
@click.option("--host", default="127.0.0.1", show_default=True,
              help="Address to listen on; other than 127.0.0.1, localhost or ::1 it requires --token-env.")
@click.option("--token-env", metavar="NAME",
              help="Require the token held by environment variable NAME on every request: the header "
                   "'Authorization: Bearer <token>', or the page opened as /?token=<token>.")
def serve(store_path, port, host, token_env):
    """Serve a read-only dashboard and JSON API of a monitoring store (optivib monitor --store), live
    while the monitor writes it; Ctrl-C stops.

    \b
    Examples:
      optivib serve site.sqlite                     # http://127.0.0.1:8050/
      optivib serve site.sqlite --port 0            # a free port
      export OPTIVIB_TOKEN=$(python -c 'import secrets; print(secrets.token_urlsafe(24))')
      optivib serve site.sqlite --host 0.0.0.0 --token-env OPTIVIB_TOKEN  # open /?token=$OPTIVIB_TOKEN
    """
    import os

    from ..serve import serve as run_server

    token = None
    if token_env is not None:
        token = os.environ.get(token_env)
        if not token:
            raise OptivibError(f"--token-env {token_env}: the environment variable is not set or empty")
    run_server(store_path, host=host, port=port, token=token, announce=click.echo)
    click.echo("stopped")
