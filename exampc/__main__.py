"""`python -m exampc` runs the command line."""

from exampc.cli import main

main()
