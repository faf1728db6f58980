"""Transformation paths against the paper's Table 1, worked examples and Algorithms 2-3."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from ballcal.calibrate import (
    CalibrationError,
    derived_transformation,
    derived_transformation_simple,
    enumerate_paths,
    full_total,
    get_path_pair_sequences,
    get_sensor_path_sequences,
    k_range,
    k_range_eq7,
    length_of_k,
    path_product,
    paths_per_length,
    paths_per_sensor,
    select_paths,
)
from ballcal.calibrate.transforms import from_xyz_rpy, invert

# Table 1 of Santos et al. 2020, transcribed: rows N = 3..10, counts per length, full total.
TABLE1 = {
    3: ([1, 1], 4),
    4: ([1, 2, 2], 15),
    5: ([1, 3, 6, 6], 64),
    6: ([1, 4, 12, 24, 24], 325),
    7: ([1, 5, 20, 60, 120, 120], 1956),
    8: ([1, 6, 30, 120, 360, 720, 720], 13699),
    9: ([1, 7, 42, 210, 840, 2520, 5040, 5040], 109600),
    10: ([1, 8, 56, 336, 1680, 6720, 20160, 40320, 40320], 986409),
}


@pytest.mark.parametrize("n", sorted(TABLE1))
def test_table1_counts(n: int) -> None:
    per_length, total = TABLE1[n]
    assert paths_per_length(n) == per_length
    assert full_total(n) == total
    assert paths_per_sensor(n) == sum(per_length)


@pytest.mark.parametrize("n", range(3, 9))
def test_enumeration_matches_table1(n: int) -> None:
    per_length, _ = TABLE1[n]
    total = 0
    for target in range(1, n):
        paths = enumerate_paths(n, 0, target)
        total += len(paths)
        lengths = [len(p) - 1 for p in paths]
        assert lengths == sorted(lengths)  # k order: by length
        assert [lengths.count(r) for r in range(1, n)] == per_length
        assert len(set(paths)) == len(paths)
        for p in paths:
            assert p[0] == 0 and p[-1] == target and len(set(p)) == len(p)
    assert total == TABLE1[n][1]


def test_n10_full_total_by_enumeration() -> None:
    assert len(enumerate_paths(10, 0, 9)) == 986409 // 9


def test_k_ranges_worked_example_n5() -> None:
    assert [k_range(5, L) for L in range(1, 5)] == [(0, 0), (1, 3), (4, 9), (10, 15)]
    assert length_of_k(5, 7) == 3
    assert [length_of_k(5, k) for k in range(16)] == [1] + [2] * 3 + [3] * 6 + [4] * 6
    with pytest.raises(CalibrationError, match="out of range"):
        length_of_k(5, 16)


def test_k_index_equals_position_in_enumeration() -> None:
    for n in range(3, 8):
        paths = enumerate_paths(n, 0, n - 1)
        for length in range(1, n):
            lo, hi = k_range(n, length)
            assert all(len(paths[k]) - 1 == length for k in range(lo, hi + 1))


def test_eq8_holds_for_eq7_and_eq7_matches_for_length3() -> None:
    for n in range(3, 12):
        for length in range(2, n):  # L = 1: both products are empty, eq. 8 fails
            k_min, k_max = k_range_eq7(n, length)
            assert k_max == (k_min - 1) * (n - length + 1)
        if n >= 4:
            assert k_range_eq7(n, 3) == k_range(n, 3)


def test_section_3_2_example_n6_l3_s4() -> None:
    expected = [
        (1, 2), (1, 3), (1, 5), (2, 1), (2, 3), (2, 5),
        (3, 1), (3, 2), (3, 5), (5, 1), (5, 2), (5, 3),
    ]  # fmt: skip
    assert get_sensor_path_sequences(6, 3, 4) == [(0, a, b, 4) for a, b in expected]


def test_section_3_2_example_n5_l2_s3_and_algorithm3() -> None:
    assert get_sensor_path_sequences(5, 2, 3) == [(0, 1, 3), (0, 2, 3), (0, 4, 3)]
    assert get_path_pair_sequences(5, 3) == [(0, 1, 3), (0, 2, 3), (0, 4, 3)]


def test_paper_eq19_paths_n4_target1() -> None:
    assert enumerate_paths(4, 0, 1) == [(0, 1), (0, 2, 1), (0, 3, 1), (0, 2, 3, 1), (0, 3, 2, 1)]


def test_general_source_and_max_length() -> None:
    paths = enumerate_paths(5, 2, 0, max_length=2)
    assert paths == [(2, 0), (2, 1, 0), (2, 3, 0), (2, 4, 0)]
    assert all(2 not in p[1:] for p in enumerate_paths(5, 2, 4))


def test_edges_restrict_paths_and_match_filtered_enumeration() -> None:
    n = 6
    rng = np.random.default_rng(3)
    all_pairs = list(itertools.combinations(range(n), 2))
    edges = [e for e in all_pairs if rng.random() < 0.6]
    edge_set = {frozenset(e) for e in edges}
    for target in range(1, n):
        full = enumerate_paths(n, 0, target)
        keep = [p for p in full if all(frozenset(s) in edge_set for s in itertools.pairwise(p))]
        assert enumerate_paths(n, 0, target, edges=edges) == keep


def test_no_path_when_disconnected() -> None:
    assert enumerate_paths(4, 0, 3, edges=[(0, 1), (1, 2)]) == []


def _pairwise_from_truth(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    ref_from = [np.eye(4)] + [
        from_xyz_rpy(*rng.uniform(-1, 1, 3), *rng.uniform(-np.pi, np.pi, 3)) for _ in range(n - 1)
    ]
    return np.array([[invert(ref_from[i]) @ ref_from[j] for j in range(n)] for i in range(n)])


def test_derived_transformation_checks_and_values() -> None:
    n = 5
    tt = _pairwise_from_truth(n)
    # k = 7 is the 4th length-3 path (k = 4..9) to sensor 4: 0 -> 2 -> 3 -> 4
    assert enumerate_paths(n, 0, 4)[7] == (0, 2, 3, 4)
    np.testing.assert_allclose(
        derived_transformation(tt, 0, 4, 7, 3, n), tt[0, 2] @ tt[2, 3] @ tt[3, 4], atol=1e-12
    )
    with pytest.warns(UserWarning, match="length 3, not L=2"):
        derived_transformation(tt, 0, 4, 7, 2, n)
    np.testing.assert_allclose(  # k < 0: first path of length L
        derived_transformation(tt, 0, 4, -1, 2, n), tt[0, 1] @ tt[1, 4], atol=1e-12
    )
    with pytest.raises(CalibrationError, match="starting sensor to be 0"):
        derived_transformation(tt, 1, 4, 3, 2, n)
    with pytest.raises(CalibrationError, match=r"eq\. 9"):
        derived_transformation(tt, 0, 5, 3, 2, n)
    with pytest.raises(CalibrationError, match=r"eq\. 9"):
        derived_transformation(tt, 0, 4, 3, 5, n)
    with pytest.raises(CalibrationError, match="out of range"):
        derived_transformation(tt, 0, 4, 16, 4, n)
    np.testing.assert_allclose(
        derived_transformation_simple(tt, 3, 3, n), tt[0, 4] @ tt[4, 3], atol=1e-12
    )
    with pytest.raises(CalibrationError, match="1 <= k <= N-2"):
        derived_transformation_simple(tt, 3, 0, n)
    # every noise-free path reproduces the truth
    for path in enumerate_paths(n, 0, 3):
        np.testing.assert_allclose(path_product(tt, path), tt[0, 3], atol=1e-12)


def test_strategies() -> None:
    n = 6
    assert select_paths("all", n, 0, 2) == enumerate_paths(n, 0, 2)
    assert select_paths("direct", n, 0, 2) == [(0, 2)]
    l2 = select_paths("length2", n, 0, 2)
    assert l2 == [(0, 2)] + [(0, j, 2) for j in (1, 3, 4, 5)]
    assert len(select_paths("max-length:3", n, 0, 2)) == 1 + 4 + 12
    longest = select_paths("longest", n, 0, 2)
    assert len(longest) == 2 and len(longest[1]) - 1 == n - 1
    nl3 = select_paths("n-length3", n, 0, 2)
    assert len(nl3) == 1 + n and all(len(p) - 1 == 3 for p in nl3[1:])
    assert set().union(*map(set, nl3)) == set(range(n))  # every sensor involved
    assert [len(p) - 1 for p in select_paths("n-length3", 3, 0, 2)] == [1, 2]
    # without the direct edge, longest still finds a long path
    edges = [(0, 1), (1, 3), (3, 2), (0, 4), (4, 2)]
    assert select_paths("longest", 5, 0, 2, edges=edges) == [(0, 1, 3, 2)]
    for bad in ("bogus", "max-length:x", "max-length:0", "all:3"):
        with pytest.raises(CalibrationError, match="strategy"):
            select_paths(bad, n, 0, 2)


def test_bad_arguments() -> None:
    with pytest.raises(CalibrationError, match="same sensor"):
        enumerate_paths(4, 1, 1)
    with pytest.raises(CalibrationError, match="not a sensor index"):
        enumerate_paths(4, 0, 4)
    with pytest.raises(CalibrationError, match="distinct sensor indices"):
        enumerate_paths(4, 0, 1, edges=[(0, 0)])
    assert math.perm(8, 3) == paths_per_length(10)[3]
