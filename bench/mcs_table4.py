"""Benchmark: a full Table 4 MCS (12 input uncertainties × 5 paths × 10⁵ samples).

Prints one row per configuration and implementation: wall and CPU seconds
(best of ``--repeat``), the 1-minute load average when the row started (the
machine is shared, so wall time is inflated when the load is above the core
count's share; CPU time is the steadier figure), and the reference/fast
ratio. ``fast`` is :func:`calibrate.mcs.run_mcs` as shipped; ``reference`` is
the same call with ``reference=True`` (the original all-float64 code path:
``rpy_matrix``, batched ``@``, ``combine_svd``'s batched SVD) on the same
draws. The last rows time building the 12 × 17 × 10⁵ noisy slot rotations
alone: ``calibrate.transforms.rpy_matrix`` (float64) against the fast path's
float32 half-angle trigonometry + :func:`calibrate.mcs.rpy_matrix_soa`
(``calibrate.mcs._slot_rotations``, in its preallocated workspace), both on
one pre-drawn chunk of noise (no random draws timed).

    .venv/bin/python bench/mcs_table4.py [--samples 100000] [--repeat 3] [--no-reference]
"""

from __future__ import annotations

import argparse
import os
import time
from collections.abc import Callable

import numpy as np

from ballcal.calibrate.mcs import (
    CHUNK_SAMPLES,
    PAPER_SIGMAS,
    Sharing,
    _compile_plan,
    _make_plan,
    _plan_nominal,
    _slot_rotations,
    _Workspace,
    atlascar2_poses,
    n_noise_slots,
    run_mcs,
)
from ballcal.calibrate.paths import enumerate_paths
from ballcal.calibrate.transforms import rpy_matrix


def _load() -> float:
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")


def _timed(fn: Callable[[], object], repeat: int) -> tuple[float, float]:
    """Best-of-``repeat`` (wall s, CPU s) of ``fn()``."""
    best_wall, best_cpu = float("inf"), float("inf")
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        fn()
        best_wall = min(best_wall, time.perf_counter() - w0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best_wall, best_cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--no-reference", action="store_true", help="time the fast path only")
    args = ap.parse_args()
    n, rows = args.samples, len(PAPER_SIGMAS)
    slots = n_noise_slots(enumerate_paths(4, 0, 1))

    def chunks() -> list[int]:
        return [min(CHUNK_SAMPLES, n - s) for s in range(0, n, CHUNK_SAMPLES)]

    noise = np.random.default_rng(0).standard_normal((3, slots, CHUNK_SAMPLES))
    noise32 = noise.astype(np.float32)

    def rpy_float64() -> None:
        for _ in range(rows):
            for c in chunks():
                rpy_matrix(noise[0, :, :c], noise[1, :, :c], noise[2, :, :c])

    plan = _make_plan(enumerate_paths(4, 0, 1), Sharing.INDEPENDENT)
    fast_plan = _compile_plan(plan, _plan_nominal(plan, atlascar2_poses()))

    def rpy_float32_soa() -> None:
        workspaces: dict[int, _Workspace] = {}
        for _ in range(rows):
            for c in chunks():
                if c not in workspaces:
                    workspaces[c] = _Workspace(fast_plan, c)
                ws = workspaces[c]
                _slot_rotations(fast_plan, ws, 1.0, noise32[:, :, :c])

    configs: list[tuple[str, Callable[[bool], object]]] = [
        ("Table 4, eq. 22 only", lambda ref: run_mcs(n_samples=n, measured=False, reference=ref)),
        ("Table 4 + measured (SVD, Euler)", lambda ref: run_mcs(n_samples=n, reference=ref)),
        (
            "Table 4 + measured, shared noise",
            lambda ref: run_mcs(n_samples=n, sharing="shared", reference=ref),
        ),
        (
            "Table 5 (3 paths) + measured",
            lambda ref: run_mcs(n_samples=n, max_length=2, reference=ref),
        ),
    ]
    print(
        f"MCS Table 4 benchmark: {rows} sigmas x 5 paths x {n} samples, "
        f"best of {args.repeat}, {os.cpu_count()} CPUs, load avg {_load():.2f}"
    )
    print(f"{'configuration':<36} {'impl':<10} {'wall s':>7} {'cpu s':>7} {'load':>5} {'ratio':>6}")

    def row(name: str, impl: str, fn: Callable[[], object], base: float | None) -> float:
        load = _load()
        wall, cpu = _timed(fn, args.repeat)
        ratio = f"{base / cpu:6.2f}" if base is not None else ""
        print(f"{name:<36} {impl:<10} {wall:>7.2f} {cpu:>7.2f} {load:>5.2f} {ratio:>6}", flush=True)
        return cpu

    for name, fn in configs:
        base = None
        if not args.no_reference:
            base = row(name, "reference", lambda fn=fn: fn(True), None)  # type: ignore[misc]
        row(name, "fast", lambda fn=fn: fn(False), base)  # type: ignore[misc]
    base = row(f"slot rotations ({rows}x{slots}x{n})", "rpy_matrix", rpy_float64, None)
    row(f"slot rotations ({rows}x{slots}x{n})", "f32 SoA", rpy_float32_soa, base)
    print("ratio = reference CPU s / fast CPU s")


if __name__ == "__main__":
    main()
