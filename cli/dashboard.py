"""`exampc dashboard`: serve the Dash dashboard, a client of the REST API."""

from __future__ import annotations

from pathlib import Path

import click


def default_api_url() -> str:
    """The API that `exampc api` serves with the same settings (EXAMPC_API_HOST / _PORT)."""
    from exampc.config import get_settings

    return get_settings().api_url


def read_token(token_file: Path | None) -> str | None:
    """The bearer token for writes: from the file when given, else EXAMPC_API_TOKEN."""
    if token_file is not None:
        token = token_file.read_text().strip()
        if not token:
            raise click.BadParameter(f"{token_file} is empty", param_hint="--token-file")
        return token
    from exampc.config import get_settings

    secret = get_settings().api_token
    return None if secret is None else secret.get_secret_value()


@click.command("dashboard")
@click.option("--host", default="127.0.0.1", show_default=True, help="Address to bind.")
@click.option("--port", default=8050, show_default=True, type=click.IntRange(1, 65535))
@click.option(
    "--api-url", default=None, help="The REST API, …/api/v1 (default: from EXAMPC_API_HOST/PORT)."
)
@click.option(
    "--token-file",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    default=None,
    help="File holding the API's bearer token (default: EXAMPC_API_TOKEN).",
)
def dashboard(host: str, port: int, api_url: str | None, token_file: Path | None) -> None:
    """Serve the dashboard on HOST:PORT; everything it shows comes from the API at --api-url."""
    import waitress
    from exampc.dashboard.app import create_app

    url = api_url or default_api_url()
    app = create_app(url, read_token(token_file))
    click.echo(f"dashboard on http://{host}:{port}/ (API {url})")
    # waitress: a production WSGI server; live pages poll every second from many tabs
    waitress.serve(app.server, host=host, port=port, threads=8, ident="exampc-dashboard")
