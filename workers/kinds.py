"""Importing this module registers every job kind (one module each)."""

from exampc.workers import campaign, ingest_job, live, training  # noqa: F401
