"""The Dask client of a worker: an existing cluster by address, or a local one."""

from __future__ import annotations

import os

from exampc.config import Settings


def dask_client(settings: Settings, n_workers: int | None = None):
    """A client of the cluster at EXAMPC_DASK_ADDRESS, else of a new local cluster.

    The local cluster has n_workers single-threaded worker processes (default:
    one per core), as closed-loop simulations are CPU-bound and hold the GIL.
    """
    from distributed import Client, LocalCluster

    if settings.dask_address:
        return Client(settings.dask_address)
    cluster = LocalCluster(
        n_workers=n_workers or os.cpu_count() or 1,
        threads_per_worker=1,
        processes=True,
        dashboard_address=None,
    )
    return Client(cluster)
