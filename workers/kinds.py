"""Importing this module registers every job kind (one module each)."""

from workers import campaign, ingest_job, live, training  # noqa: F401
