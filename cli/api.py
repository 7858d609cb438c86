"""`exampc api`: serve the REST API (uvicorn) on the configured store."""

from __future__ import annotations

import click


@click.command("api")
@click.option("--host", help="address to bind (default: EXAMPC_API_HOST, 127.0.0.1)")
@click.option("--port", type=int, help="port (default: EXAMPC_API_PORT, 8000)")
@click.option(
    "--workers",
    type=click.IntRange(1, 64),
    default=1,
    show_default=True,
    help="server processes, each on its own SO_REUSEPORT socket (the kernel spreads clients)",
)
@click.option(
    "--access-log/--no-access-log",
    default=False,
    show_default=True,
    help="log a line per request (costs about a tenth of a prediction's time)",
)
@click.option(
    "--upgrade/--no-upgrade",
    default=True,
    show_default=True,
    help="upgrade the store's schema first; --no-upgrade only checks it (`exampc up` upgraded)",
)
def api(host: str | None, port: int | None, workers: int, access_log: bool, upgrade: bool) -> None:
    """Serve the REST API under /api/v1 (OpenAPI at /docs); the store is upgraded first."""
    from exampc.backend.serve import serve
    from exampc.config import get_settings
    from exampc.store.migrate import check_current
    from exampc.store.migrate import upgrade as upgrade_schema

    settings = get_settings()
    # once, before any server process starts: they only check the schema
    (upgrade_schema if upgrade else check_current)(settings.url)
    serve(host or settings.api_host, port or settings.api_port, workers, access_log)
