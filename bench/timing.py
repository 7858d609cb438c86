"""What every benchmark here shares: the median wall time of repeated runs."""

from __future__ import annotations

import time

import numpy as np


def timed(fn, repeat: int) -> tuple[float, object]:
    """Median wall time (s) of fn() over repeat runs, and its last result."""
    runs, out = [], None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        runs.append(time.perf_counter() - start)
    return float(np.median(runs)), out
