"""`exampc`: the project's one command line. Each command group lives in its own module."""

import click

from exampc.cli.embedding import embedding


@click.group()
@click.version_option(package_name="exampc")
def main() -> None:
    """ExAMPC: explainable and approximate NMPC."""


main.add_command(embedding)
