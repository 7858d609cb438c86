"""REST API (FastAPI): a thin shell around the core and the store."""
