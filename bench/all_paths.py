"""Benchmark: exact all-paths combine by subset DP vs brute-force path enumeration.

For N = 4…20 sensors with inconsistent (noisy) pairwise transforms, computes
the SVD-combined ⁰T̂ₘ over *all* simple paths for every target sensor m, by
``calibrate.allpaths.combine_all_paths`` and — where feasible — by enumerating
every path (``calibrate.paths.enumerate_paths``), multiplying the transforms
along it (batched per length) and calling ``combine_svd`` /
``combine_translations``. Both run in the same process; the table shows their
times, the ratio and the largest difference of the results.

    .venv/bin/python bench/all_paths.py [--json] [--max-n 20] [--max-enumerate 10]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from ballcal.calibrate.allpaths import combine_all_paths
from ballcal.calibrate.combine import combine_svd, combine_translations
from ballcal.calibrate.paths import enumerate_paths, full_total
from ballcal.calibrate.transforms import from_xyz_rpy


def noisy_pairwise(n: int, seed: int = 0) -> np.ndarray:
    """(n, n, 4, 4) pairwise transforms: truth ∘ independent noise (0.05 rad, 5 cm)."""
    rng = np.random.default_rng(seed)
    ref_from = [np.eye(4)] + [
        from_xyz_rpy(*rng.uniform(-1, 1, 3), *rng.uniform(-np.pi, np.pi, 3)) for _ in range(n - 1)
    ]
    out = np.empty((n, n, 4, 4))
    for i in range(n):
        for j in range(n):
            noise = from_xyz_rpy(*rng.normal(scale=0.05, size=3), *rng.normal(scale=0.05, size=3))
            out[i, j] = np.linalg.inv(ref_from[i]) @ ref_from[j] @ noise
    return out


def enumerate_combine(tt: np.ndarray) -> np.ndarray:
    """Brute force: every path to every target, batched products, SVD + mean."""
    n = tt.shape[0]
    out = np.tile(np.eye(4), (n, 1, 1))
    for m in range(1, n):
        paths = enumerate_paths(n, 0, m)
        rot_sum = np.zeros((3, 3))
        t_sum = np.zeros(3)
        by_len: dict[int, list[tuple[int, ...]]] = {}
        for p in paths:
            by_len.setdefault(len(p), []).append(p)
        for group in by_len.values():
            idx = np.array(group)
            prod = tt[idx[:, 0], idx[:, 1]]
            for k in range(1, idx.shape[1] - 1):
                prod = prod @ tt[idx[:, k], idx[:, k + 1]]
            rot_sum += prod[:, :3, :3].sum(axis=0)
            t_sum += prod[:, :3, 3].sum(axis=0)
        out[m, :3, :3] = combine_svd(rot_sum[None])
        out[m, :3, 3] = combine_translations((t_sum / len(paths))[None])
    return out


def best_of(fn, repeat: int) -> tuple[float, np.ndarray]:  # type: ignore[no-untyped-def]
    best, result = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        best = min(best, time.perf_counter() - t0)
    return best, result  # type: ignore[return-value]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("--json", action="store_true", help="print JSON rows instead of a table")
    ap.add_argument("--min-n", type=int, default=4)
    ap.add_argument("--max-n", type=int, default=20)
    ap.add_argument("--max-enumerate", type=int, default=10, help="largest N to brute-force")
    ap.add_argument("--repeat", type=int, default=3, help="best of R for N <= 12")
    args = ap.parse_args()
    rows = []
    if not args.json:
        print(
            f"{'N':>3} {'paths (all targets)':>22} {'dp_s':>10} {'enumerate_s':>12} "
            f"{'enum/dp':>9} {'max |diff|':>11}",
            flush=True,
        )
    for n in range(args.min_n, args.max_n + 1):
        tt = noisy_pairwise(n, seed=n)
        repeat = args.repeat if n <= 12 else 1
        dp_s, dp = best_of(lambda tt=tt: combine_all_paths(tt, 0)[0], repeat)
        enum_s = None
        diff = None
        if n <= args.max_enumerate:
            enum_s, brute = best_of(lambda tt=tt: enumerate_combine(tt), 1)
            diff = float(np.abs(brute - dp).max())
        row = {"n_sensors": n, "n_paths": full_total(n), "dp_s": dp_s, "enumerate_s": enum_s}
        rows.append(row)
        if not args.json:
            ratio = f"{enum_s / dp_s:9.0f}" if enum_s is not None else f"{'-':>9}"
            e = f"{enum_s:12.4f}" if enum_s is not None else f"{'-':>12}"
            d = f"{diff:11.1e}" if diff is not None else f"{'-':>11}"
            print(f"{n:>3} {full_total(n):>22,} {dp_s:10.4f} {e} {ratio} {d}", flush=True)
    if args.json:
        print(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
