"""`python -m exampc.cli` runs the command line (the console script `exampc` is the same)."""

from exampc.cli import main

main()
