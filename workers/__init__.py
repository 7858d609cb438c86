"""Worker processes: durable jobs from the store, fanned out on Dask."""
