"""Benchmark of minsub_core's update (ALGORITHM.md section 4): ``python bench/bench_core.py``.

Times one ``minsub_update`` call (J and support vectors at alpha_t, exact alpha_{t+1}, support
vectors at alpha_{t+1}, w_{t+1}, gamma / gamma_exact / gamma_strict / gamma_k against a
reference set of the same size as D) for K = 4 features and N = 100 .. 1e6 demonstrations, and
prints the median (and min/max) over several repeats, plus a per-step breakdown at N = 1e5.
The figures in docs/BENCHMARKS.md come from this script. Not a test: machines are noisy.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from collections.abc import Callable

import numpy as np

from minsub_core import (
    MinSubParams,
    dominance,
    dominance_per_feature,
    exact_alpha,
    minsub_update,
    strict_dominance,
    subdominance,
    support_vectors,
    update_weights,
)

K = 4
SIZES = (100, 1_000, 10_000, 100_000, 1_000_000)


def _problem(n: int, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    demos = rng.normal(size=(n, K))
    return {
        "learner": np.median(demos, axis=0) + rng.normal(scale=0.3, size=K),
        "demos": demos,
        "reference": demos.copy(),
        "alpha": np.ones(K),
        "w": np.ones(K),
        "w0": np.ones(K),
    }


def _time(fn: Callable[[], object], repeats: int) -> list[float]:
    fn()  # warm-up
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


def _repeats(n: int) -> int:
    return 51 if n <= 10_000 else (21 if n <= 100_000 else 7)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--sizes", type=int, nargs="*", default=list(SIZES))
    args = parser.parse_args()

    print(f"python {platform.python_version()}, numpy {np.__version__}, {platform.machine()}, ")
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"{os.cpu_count()} CPUs, {platform.platform()}, load average {load}")
    print(f"K = {K}; times in ms, median [min, max] over repeats\n")
    variants = {
        "exact": MinSubParams(),
        "exact, sv_cap=0.1": MinSubParams(sv_cap=0.1),
        "eg": MinSubParams(alpha_update="eg"),
    }
    header = f"{'N':>9} {'repeats':>7} " + " ".join(f"{name:>26}" for name in variants)
    print(header)
    for n in args.sizes:
        p = _problem(n)
        reps = _repeats(n)
        cells = []
        for params in variants.values():

            def run(params: MinSubParams = params, p: dict[str, np.ndarray] = p) -> object:
                return minsub_update(t=3, params=params, **p)

            ts = [1e3 * x for x in _time(run, reps)]
            cells.append(f"{statistics.median(ts):9.3f} [{min(ts):7.3f}, {max(ts):7.3f}]")
        print(f"{n:>9} {reps:>7} " + " ".join(f"{c:>26}" for c in cells))

    n = 100_000
    p = _problem(n)
    f, d, a = p["learner"], p["demos"], p["alpha"]
    a_next = exact_alpha(f, d, lam=0.01, alpha_max=100.0, alpha_min=0.5)
    steps: dict[str, Callable[[], object]] = {
        "subdominance J": lambda: subdominance(f, d, a, lam=0.01),
        "support_vectors": lambda: support_vectors(f, d, a),
        "support_vectors, cap=0.1": lambda: support_vectors(f, d, a, cap=0.1),
        "exact_alpha": lambda: exact_alpha(f, d, lam=0.01, alpha_max=100.0, alpha_min=0.5),
        "update_weights": lambda: update_weights(p["w"], f, d, a_next, eta=0.25, w0=p["w0"]),
        "gamma + gamma_k + strict": lambda: (
            dominance(f, d, tol=0.01),
            dominance(f, d),
            strict_dominance(f, d),
            dominance_per_feature(f, d, tol=0.01),
        ),
    }
    print(f"\nbreakdown at N = {n} (public functions, each with its own input checks), ms:")
    for name, fn in steps.items():
        ts = [1e3 * x for x in _time(fn, 21)]
        print(f"  {name:<26} {statistics.median(ts):8.3f} [{min(ts):7.3f}, {max(ts):7.3f}]")


if __name__ == "__main__":
    main()
