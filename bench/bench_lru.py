"""The API's caches: the hand-written `Lru` against cachetools' `LRUCache` behind the same lock.

Run: python bench/bench_lru.py (needs `pip install cachetools`, which the project does not
depend on). Measures `get_or_make` on a hit and on a miss (a new key, so an eviction too)
in a loop over a full cache of 512 entries (`EXAMPC_EXPLANATIONS_KEPT`'s default), the
median of 7 runs, in ns per call. The model, explanation and basis caches keep `Lru` while
cachetools is not faster: it is the measure for switching.
"""

from __future__ import annotations

import statistics
import sys
import threading
import time

from exampc.backend.served import Lru

try:
    from cachetools import LRUCache
except ImportError:
    sys.exit("bench_lru needs cachetools: pip install cachetools")

CALLS, RUNS, SIZE = 100_000, 7, 512


class CachetoolsLru:
    """`Lru`'s interface over `cachetools.LRUCache`, which is not thread-safe by itself."""

    def __init__(self, size: int):
        self._items = LRUCache(maxsize=size)
        self._lock = threading.Lock()

    def get(self, key):
        with self._lock:
            return self._items.get(key)

    def put(self, key, value) -> None:
        with self._lock:
            self._items[key] = value

    def get_or_make(self, key, make):
        value = self.get(key)
        if value is None:
            value = make()
            self.put(key, value)
        return value


def per_call(cache_type, miss: bool) -> float:
    """Seconds per get_or_make over CALLS calls on a full cache."""
    cache = cache_type(SIZE)
    for k in range(SIZE):
        cache.put(k, k + 1)
    start = time.perf_counter()
    for i in range(CALLS):
        cache.get_or_make(SIZE + i if miss else i % SIZE, lambda: 1)
    return (time.perf_counter() - start) / CALLS


def main() -> None:
    for case, miss in (("hit", False), ("miss", True)):
        for cache_type in (Lru, CachetoolsLru):
            runs = [per_call(cache_type, miss) for _ in range(RUNS)]
            median = statistics.median(runs) * 1e9
            print(f"{case:4s}  {cache_type.__name__:13s}  {median:6.0f} ns per get_or_make")


if __name__ == "__main__":
    main()
