"""Session-wide settings of the test suite.

One math-library thread per process: the tests run an API, workers, Dask
processes, a browser and the suite itself side by side on a couple of cores,
and a thread pool per process (OpenMP, OpenBLAS, PyTorch) fighting over them
made the suite about twice as slow. Set before numpy or torch is imported by
any test module; the processes the tests start inherit it.

Under pytest-xdist (pyproject's addopts) each process takes whole test files; the
files that hold a `slow` test are collected first, so that the longest start first
and the processes finish near together instead of one waiting on the last lap.
"""

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")


def pytest_collection_modifyitems(items):
    slow = {item.path for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.path not in slow)  # stable: each file's order kept
