"""Session-wide settings of the test suite.

One math-library thread per process: the tests run an API, workers, Dask
processes, a browser and the suite itself side by side on a couple of cores,
and a thread pool per process (OpenMP, OpenBLAS, PyTorch) fighting over them
made the suite about twice as slow. Set before numpy or torch is imported by
any test module; the processes the tests start inherit it.
"""

import os

for _name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_name, "1")
