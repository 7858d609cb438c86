"""`exampc`: the project's one command line. Each command group lives in its own module."""

import click
from exampc.cli import racing  # noqa: F401  (registers "simulate racing")
from exampc.cli.api import api
from exampc.cli.dashboard import dashboard
from exampc.cli.embedding import embedding
from exampc.cli.simulate import simulate
from exampc.cli.store import campaign, ingest, worker
from exampc.cli.train import train_command
from exampc.cli.up import up


@click.group()
@click.version_option(package_name="exampc")
def main() -> None:
    """ExAMPC: explainable and approximate NMPC."""


main.add_command(embedding)
main.add_command(train_command)
main.add_command(ingest)
main.add_command(worker)
main.add_command(campaign)
main.add_command(dashboard)
main.add_command(api)
main.add_command(simulate)
main.add_command(up)
