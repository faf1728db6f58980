"""Benchmark: a full Table 4 MCS (12 input uncertainties × 5 paths × 10⁵ samples).

Prints one table row per configuration: wall and CPU seconds (best of
``--repeat``), and the share spent building the noisy rotations with
``calibrate.transforms.rpy_matrix`` (eq. 10; 17 per sample and row).

    .venv/bin/python bench/mcs_table4.py [--samples 100000] [--repeat 1]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from calibrate.mcs import PAPER_SIGMAS, n_noise_slots, run_mcs
from calibrate.paths import enumerate_paths
from calibrate.transforms import rpy_matrix


def _timed(fn: object, repeat: int) -> tuple[float, float]:
    best_wall, best_cpu = float("inf"), float("inf")
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()  # type: ignore[operator]
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best_wall, best_cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=1)
    args = ap.parse_args()
    n, rows = args.samples, len(PAPER_SIGMAS)
    paths = enumerate_paths(4, 0, 1)
    slots = n_noise_slots(paths)

    def rpy_only() -> None:
        rng = np.random.default_rng(0)
        for _ in range(rows):
            for start in range(0, n, 2048):
                c = min(2048, n - start)
                a = rng.standard_normal((3, slots, c))
                rpy_matrix(a[0], a[1], a[2])

    configs = [
        ("Table 4, eq. 22 only", lambda: run_mcs(n_samples=n, measured=False)),
        ("Table 4 + measured (SVD, Euler)", lambda: run_mcs(n_samples=n)),
        ("Table 4 + measured, shared noise", lambda: run_mcs(n_samples=n, sharing="shared")),
        ("Table 5 (3 paths) + measured", lambda: run_mcs(n_samples=n, max_length=2)),
        (f"rpy_matrix alone ({rows}x{slots}x{n} rotations)", rpy_only),
    ]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"MCS Table 4 benchmark: {rows} sigmas x 5 paths x {n} samples, load avg {load:.2f}")
    print(f"{'configuration':<46} {'wall s':>8} {'cpu s':>8}")
    for name, fn in configs:
        wall, cpu = _timed(fn, args.repeat)
        print(f"{name:<46} {wall:>8.2f} {cpu:>8.2f}")


if __name__ == "__main__":
    main()
