"""Exact all-paths DP against brute-force enumeration; MPW strategies and combines."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ballcal.calibrate import (
    CalibrationError,
    all_paths_sums,
    combine_all_paths,
    combine_svd,
    combine_translations,
    enumerate_paths,
    mpw_estimates,
    path_product,
    paths_per_length,
)
from ballcal.calibrate.transforms import from_xyz_rpy, invert


def _noisy_pairwise(n: int, seed: int, noise: float = 0.2) -> np.ndarray:
    """Inconsistent pairwise transforms (every entry independent), like real measurements."""
    rng = np.random.default_rng(seed)
    return np.array(
        [
            [
                from_xyz_rpy(*rng.normal(size=3), *rng.normal(scale=noise * 5, size=3))
                for _ in range(n)
            ]
            for _ in range(n)
        ]
    )


def _consistent_pairwise(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    ref_from = np.array(
        [np.eye(4)]
        + [
            from_xyz_rpy(*rng.uniform(-1, 1, 3), *rng.uniform(-np.pi, np.pi, 3))
            for _ in range(n - 1)
        ]
    )
    tt = np.array([[invert(ref_from[i]) @ ref_from[j] for j in range(n)] for i in range(n)])
    return tt, ref_from


def _brute(tt, source, target, weight_of_length, max_length=None, edges=None):  # type: ignore[no-untyped-def]
    paths = enumerate_paths(tt.shape[0], source, target, max_length=max_length, edges=edges)
    prods = np.array([path_product(tt, p) for p in paths])
    lengths = np.array([len(p) - 1 for p in paths])
    counts = np.bincount(lengths)
    w = np.array([weight_of_length(L, counts[L]) for L in lengths])
    return combine_svd(prods[:, :3, :3], w), combine_translations(prods[:, :3, 3], w), len(paths)


@pytest.mark.parametrize("n", [3, 4, 5, 6, 7])
@pytest.mark.parametrize("weighting", ["uniform", "per-length"])
def test_dp_equals_enumeration(n: int, weighting: str) -> None:
    tt = _noisy_pairwise(n, seed=n)
    source = 0 if n % 2 else 1  # also a non-zero source
    out, n_paths = combine_all_paths(tt, source, length_weights=weighting)

    def wl(length: int, count: int) -> float:
        return 1.0 if weighting == "uniform" else 1.0 / count

    for m in range(n):
        if m == source:
            np.testing.assert_allclose(out[m], np.eye(4))
            continue
        r, t, k = _brute(tt, source, m, wl)
        assert n_paths[m] == k == sum(paths_per_length(n))
        np.testing.assert_allclose(out[m, :3, :3], r, atol=1e-9, rtol=0)
        np.testing.assert_allclose(out[m, :3, 3], t, atol=1e-9, rtol=0)


def test_dp_per_length_sums_and_counts() -> None:
    tt = _noisy_pairwise(6, seed=11)
    sums, counts = all_paths_sums(tt, 0)
    for m in range(1, 6):
        assert counts[m].tolist() == paths_per_length(6)
        for length in range(1, 6):
            paths = [p for p in enumerate_paths(6, 0, m) if len(p) - 1 == length]
            brute = np.sum([path_product(tt, p) for p in paths], axis=0)
            np.testing.assert_allclose(sums[m, length - 1], brute, atol=1e-9, rtol=1e-12)


@pytest.mark.parametrize("max_length", [1, 2, 3])
def test_dp_max_length_and_edges_equal_enumeration(max_length: int) -> None:
    n = 7
    tt = _noisy_pairwise(n, seed=3)
    rng = np.random.default_rng(4)
    edges = [e for e in itertools.combinations(range(n), 2) if rng.random() < 0.7]
    out, n_paths = combine_all_paths(
        tt, 0, max_length=max_length, edges=edges, length_weights=lambda L: 1.0 / L
    )
    for m in range(1, n):
        paths = enumerate_paths(n, 0, m, max_length=max_length, edges=edges)
        assert n_paths[m] == len(paths)
        if not paths:
            assert np.isnan(out[m]).all()
            continue
        r, t, _ = _brute(tt, 0, m, lambda L, c: 1.0 / L, max_length=max_length, edges=edges)
        np.testing.assert_allclose(out[m, :3, :3], r, atol=1e-9, rtol=0)
        np.testing.assert_allclose(out[m, :3, 3], t, atol=1e-9, rtol=0)


def test_dp_n16_counts_match_table_formula() -> None:
    tt, ref_from = _consistent_pairwise(16, seed=1)
    out, n_paths = combine_all_paths(tt, 0)
    assert n_paths[5] == sum(paths_per_length(16))  # 1.3e12 paths per sensor, not enumerated
    np.testing.assert_allclose(out, ref_from, atol=1e-9)


STRATEGIES = ["all", "max-length:2", "max-length:3", "length2", "longest", "n-length3", "direct"]


@pytest.mark.parametrize("combine", ["svd", "euler", "quaternion"])
@pytest.mark.parametrize("strategy", STRATEGIES)
def test_noise_free_exact_for_every_strategy_and_combine(strategy: str, combine: str) -> None:
    tt, ref_from = _consistent_pairwise(5, seed=7)
    est = mpw_estimates(tt, 0, strategy=strategy, combine=combine)
    np.testing.assert_allclose(est.source_from, ref_from, atol=1e-9)
    assert est.exact_dp == (combine == "svd" and strategy not in ("longest", "n-length3"))


def test_enumerated_strategy_n_length3_equals_brute() -> None:
    tt = _noisy_pairwise(5, seed=9)
    enum = mpw_estimates(tt, 0, strategy="n-length3", combine="svd")
    for m in range(1, 5):
        paths = [(0, m), *[p for p in enumerate_paths(5, 0, m) if len(p) == 4][:5]]
        prods = np.array([path_product(tt, p) for p in paths])
        np.testing.assert_allclose(enum.source_from[m, :3, :3], combine_svd(prods[:, :3, :3]))
        np.testing.assert_allclose(enum.source_from[m, :3, 3], prods[:, :3, 3].mean(0))


def test_enumeration_limit_and_bad_args() -> None:
    tt, _ = _consistent_pairwise(9, seed=2)
    with pytest.raises(CalibrationError, match="exceed 1000"):
        mpw_estimates(tt, 0, strategy="all", combine="euler", max_enumerated_paths=1000)
    with pytest.raises(CalibrationError, match="combine method"):
        mpw_estimates(tt, 0, combine="median")
    with pytest.raises(CalibrationError, match="expected pairwise"):
        all_paths_sums(np.zeros((3, 4, 4)))
    with pytest.raises(CalibrationError, match="length weighting"):
        combine_all_paths(tt, 0, length_weights="shortest")


def test_max_length_zero_is_an_error_on_every_route() -> None:
    tt, _ = _consistent_pairwise(4, seed=3)
    for combine in ("svd", "euler"):
        with pytest.raises(CalibrationError, match="L >= 1"):
            mpw_estimates(tt, 0, strategy="max-length:0", combine=combine)


@pytest.mark.parametrize("combine", ["svd", "euler", "quaternion"])
def test_algorithm1_equals_length2_strategy(combine: str) -> None:
    from ballcal.calibrate.mpw import algorithm1

    tt = _noisy_pairwise(6, seed=5, noise=0.05)
    np.testing.assert_allclose(
        algorithm1(tt, combine),
        mpw_estimates(tt, 0, strategy="length2", combine=combine).source_from,
        atol=1e-9,
    )
    truth_tt, ref_from = _consistent_pairwise(6, seed=6)
    np.testing.assert_allclose(algorithm1(truth_tt, combine), ref_from, atol=1e-9)


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(3, 6),
    seed=st.integers(0, 2**16),
    max_length=st.one_of(st.none(), st.integers(1, 5)),
    density=st.floats(0.3, 1.0),
)
def test_dp_equals_enumeration_property(n, seed, max_length, density) -> None:  # type: ignore[no-untyped-def]
    rng = np.random.default_rng(seed)
    tt = _noisy_pairwise(n, seed=seed)
    source = int(rng.integers(n))
    edges = [e for e in itertools.combinations(range(n), 2) if rng.random() < density]
    out, n_paths = combine_all_paths(
        tt, source, max_length=max_length, edges=edges, length_weights="per-length"
    )
    for m in range(n):
        if m == source:
            continue
        paths = enumerate_paths(n, source, m, max_length=max_length, edges=edges)
        assert n_paths[m] == len(paths)
        if not paths:
            assert np.isnan(out[m]).all()
            continue
        r, t, _ = _brute(tt, source, m, lambda L, c: 1.0 / c, max_length=max_length, edges=edges)
        np.testing.assert_allclose(out[m, :3, :3], r, atol=1e-9, rtol=0)
        np.testing.assert_allclose(out[m, :3, 3], t, atol=1e-9, rtol=0)
