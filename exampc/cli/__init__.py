"""`exampc`: the project's one command line. Each command group lives in its own module."""

import click

from exampc.cli.embedding import embedding
from exampc.cli.train import train_command


@click.group()
@click.version_option(package_name="exampc")
def main() -> None:
    """ExAMPC: explainable and approximate NMPC."""


main.add_command(embedding)
main.add_command(train_command)
