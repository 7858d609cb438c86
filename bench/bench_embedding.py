"""Embedding benchmark: decode, fit and hull points for 100 000 trajectories x 10 variables.

Run: python bench/bench_embedding.py [--batch 100000] [--repeat 5]
Prints the median wall time of each operation and its cost per trajectory set
(10 variables on the 350-point, 20 ms grid of a 7 s horizon). Goal: each < 1 s.
Decoded samples go into one preallocated float64 buffer (2.8 GB); the fit reads
them back from it.
"""

from __future__ import annotations

import argparse

import numpy as np
from timing import timed

from exampc.hull import hull_points
from exampc.spline import SplineLayout, basis_matrix, fit_operator


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=100_000)
    parser.add_argument("--variables", type=int, default=10)
    parser.add_argument("--chunk", type=int, default=10_000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()

    layout = SplineLayout(horizon=7.0, sections=3, order=4, regions=2)
    grid = layout.grid(0.02)
    rng = np.random.default_rng(0)
    coefs = rng.normal(size=(args.batch, args.variables, 3, 5))
    flat = coefs.reshape(-1, layout.n_coef)
    step = args.chunk * args.variables
    chunks = range(0, flat.shape[0], step)
    samples = np.empty((flat.shape[0], grid.size))
    samples.fill(0.0)  # touch the pages once, so the timings see steady-state memory

    # Decode: the basis is built once per time grid, then one matrix product per chunk.
    def decode_all():
        basis_t = basis_matrix(layout, grid).T.copy()
        for i in chunks:
            np.matmul(flat[i : i + step], basis_t, out=samples[i : i + step])

    # Fit (C0-continuous least squares): one constant operator for the grid.
    def fit_all():
        g_t = fit_operator(layout, grid, continuity=0).T.copy()
        for i in chunks:
            samples[i : i + step] @ g_t

    def hulls_all():
        for i in chunks:
            hull_points(layout, flat[i : i + step].reshape(-1, args.variables, 3, 5))

    print(
        f"{args.batch} trajectories x {args.variables} variables, "
        f"{layout.n_coef} coefficients / {grid.size} samples per variable, median of {args.repeat}"
    )
    print(f"{'operation':<12}{'time (s)':>10}{'per trajectory (us)':>22}")
    for name, fn in [("decode", decode_all), ("fit", fit_all), ("hull points", hulls_all)]:
        t, _ = timed(fn, args.repeat)
        print(f"{name:<12}{t:>10.3f}{1e6 * t / args.batch:>22.2f}")


if __name__ == "__main__":
    main()
