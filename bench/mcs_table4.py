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

The first row, ``plain``, is the baseline the fast path is held to: section 4 written the
obvious way in plain numpy (:func:`plain_numpy_table4`, in this file and sharing no code
with ``calibrate.mcs``): per input uncertainty and path, 4×4 homogeneous matrices of every
noisy base transform (eq. 21, eq. 10 element by element, rigid inverses by transposition)
for all samples, ``np.matmul`` along the path, eq. 11, mean and std, eq. 22. The
``fast/plain`` lines divide ``fast`` CPU s by it: "Table 4, eq. 22 only" computes the same
outputs; "+ measured" adds the per-sample SVD and Euler combinations the baseline lacks.
Before timing, the baseline and ``run_mcs`` are checked to agree within 8 Monte Carlo
standard errors.

    .venv/bin/python bench/mcs_table4.py [--samples 100000] [--repeat 3] [--no-reference]
"""

from __future__ import annotations

import argparse
import itertools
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


def _plain_rpy(phi: np.ndarray, theta: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """(n, 3, 3) Rz(φ)·Ry(θ)·Rx(ψ), eq. 10 written out element by element."""
    cf, sf, ct, st = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    return np.stack(
        [
            np.stack([cf * ct, cf * st * sp - sf * cp, cf * st * cp + sf * sp], axis=-1),
            np.stack([sf * ct, sf * st * sp + cf * cp, sf * st * cp - cf * sp], axis=-1),
            np.stack([-st, ct * sp, ct * cp], axis=-1),
        ],
        axis=-2,
    )


def plain_numpy_table4(n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Section 4 in plain numpy: per input σ, the (K, 6) mean and std of the path variables
    ``(φ, θ, ψ, t_x, t_y, t_z)`` of every path 0 → 1 of atlascar2 (independent noise)."""
    poses = atlascar2_poses()
    paths = enumerate_paths(4, 0, 1)
    rng = np.random.default_rng(seed)

    def noisy_base(j: int, sigma: float) -> np.ndarray:  # (n, 4, 4) eq. 21 draw of 0Tj
        x = poses[j - 1]
        d = rng.standard_normal((n, 6)) * sigma
        t = np.zeros((n, 4, 4))
        t[:, :3, :3] = _plain_rpy(x[3] + d[:, 3], x[4] + d[:, 4], x[5] + d[:, 5])
        t[:, :3, 3] = x[:3] + d[:, :3]
        t[:, 3, 3] = 1.0
        return t

    out = []
    for sigma in PAPER_SIGMAS:
        means, stds = [], []
        for path in paths:
            m = np.broadcast_to(np.eye(4), (n, 4, 4)).copy()
            for i, j in itertools.pairwise(path):
                hop = noisy_base(j, sigma)
                if i != 0:  # iTj = (0Ti)^-1 0Tj from independent copies
                    base_i = noisy_base(i, sigma)
                    inv = np.zeros_like(base_i)  # rigid inverse: (R^T, -R^T t)
                    inv[:, :3, :3] = np.swapaxes(base_i[:, :3, :3], -1, -2)
                    inv[:, :3, 3] = -np.einsum("nij,nj->ni", inv[:, :3, :3], base_i[:, :3, 3])
                    inv[:, 3, 3] = 1.0
                    hop = inv @ hop
                m = m @ hop
            r = m[:, :3, :3]
            phi = np.arctan2(r[:, 1, 0], r[:, 0, 0])
            theta = np.arctan2(-r[:, 2, 0], np.hypot(r[:, 2, 1], r[:, 2, 2]))
            psi = np.arctan2(r[:, 2, 1], r[:, 2, 2])
            v = np.column_stack([phi, theta, psi, m[:, :3, 3]])
            means.append(v.mean(axis=0))
            stds.append(v.std(axis=0, ddof=1))
        out.append((np.array(means), np.array(stds)))
    return out


def _check_plain_agrees(n: int) -> None:
    """The baseline computes what ``run_mcs`` computes: every std within 8 SE (SE = s/√(2n)
    of one estimate; the two runs are independent and the large-σ angles heavy-tailed)."""
    plain = plain_numpy_table4(n, seed=1)
    fast = run_mcs(n_samples=n, measured=False, seed=2)
    for (_, std_p), row in zip(plain, fast.rows, strict=True):
        tol = 8.0 * row.std / np.sqrt(2.0 * n) + 1e-12
        if not np.all(np.abs(std_p - row.std) <= tol):
            raise SystemExit("plain numpy baseline disagrees with run_mcs: not a fair baseline")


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

    _check_plain_agrees(min(n, 20_000))
    plain = row("Table 4, eq. 22 only", "plain", lambda: plain_numpy_table4(n), None)
    for name, fn in configs:
        base = None
        if not args.no_reference:
            base = row(name, "reference", lambda fn=fn: fn(True), None)  # type: ignore[misc]
        fast = row(name, "fast", lambda fn=fn: fn(False), base)  # type: ignore[misc]
        if name in ("Table 4, eq. 22 only", "Table 4 + measured (SVD, Euler)"):
            print(f"{'':<36} {'fast/plain':<10} {'':>7} {fast / plain:>7.2f}  (target <= 0.5)")
    base = row(f"slot rotations ({rows}x{slots}x{n})", "rpy_matrix", rpy_float64, None)
    row(f"slot rotations ({rows}x{slots}x{n})", "f32 SoA", rpy_float32_soa, base)
    print("ratio = reference CPU s / fast CPU s; fast/plain = fast CPU s / plain numpy CPU s")


if __name__ == "__main__":
    main()
