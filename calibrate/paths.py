"""Transformation paths of the multi-pairwise method (Santos et al. 2020, section 3.2).

A *path* is the sequence of sensor indices visited from ``source`` to ``target``:
``(0, 2, 1)`` is ⁰T̃₂·²T̃₁ (post-multiplied, so the product maps sensor-1 points
into sensor 0). Its *length* is the number of transforms (``len(path) - 1``).
Paths are simple: no sensor appears twice, so the reference ``source`` is never
an intermediate (the paper's "ⁿT̃₀ is never part of a path").

Ordering follows the paper's index ``k``: the direct path is ``k = 0``, then all
length-2 paths, then length 3, ...; within a length the intermediate sensors
run through the ordered permutations of ``{0..N-1} \\ {source, target}``
(lexicographic, as in the paper's examples). For N = 5 the ranges are
``0 | 1..3 | 4..9 | 10..15``.

Note on eq. 7: the paper's closed form ``K_min = Π_{r=2}^{L-1}(N-r) + 1`` agrees
with the worked example and Table 1 only for L = 3 (and for L = 2 if the empty
product is read as 0). The true first index is the cumulative count
``Σ_{r<L} P(N-2, r-1)``; :func:`k_range` implements that, :func:`k_range_eq7`
the printed formula (for which eq. 8 holds identically).
"""

from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Collection, Iterator, Sequence

import numpy as np
import numpy.typing as npt

from ballcal.calibrate.errors import CalibrationError

Path = tuple[int, ...]


def permutations_count(n: int, r: int) -> int:
    """``P(n, r) = n! / (n - r)!`` — arrangements without repetition (0 when r > n)."""
    if n < 0 or r < 0:
        raise CalibrationError(f"permutations_count: expected n, r >= 0, got n={n}, r={r}")
    return math.perm(n, r)


def paths_per_length(n_sensors: int) -> list[int]:
    """Number of paths of length 1 … N−1 per sensor: ``P(N−2, r−1)`` (Table 1 row)."""
    _check_n(n_sensors)
    return [permutations_count(n_sensors - 2, r - 1) for r in range(1, n_sensors)]


def paths_per_sensor(n_sensors: int, max_length: int | None = None) -> int:
    """``Q_N`` of eq. 3: the number of paths from the reference to one sensor.

    With ``max_length`` only paths of length ≤ ``max_length`` are counted.
    """
    counts = paths_per_length(n_sensors)
    if max_length is not None:
        counts = counts[: max(0, max_length)]
    return sum(counts)


def full_total(n_sensors: int, max_length: int | None = None) -> int:
    """Table 1's "full total": ``(N − 1) · Q_N`` paths over all N − 1 target sensors."""
    return (n_sensors - 1) * paths_per_sensor(n_sensors, max_length)


def k_range(n_sensors: int, length: int) -> tuple[int, int]:
    """Inclusive range ``(K_min, K_max)`` of the path index k for paths of ``length``.

    Cumulative over Table 1's row, so it reproduces the paper's worked example
    (N = 5: L=1 → (0, 0), L=2 → (1, 3), L=3 → (4, 9), L=4 → (10, 15)).
    """
    _check_n(n_sensors)
    if not 1 <= length < n_sensors:
        raise CalibrationError(
            f"k_range: expected 0 < L < N (eq. 9), got L={length}, N={n_sensors}"
        )
    counts = paths_per_length(n_sensors)
    k_min = sum(counts[: length - 1])
    return k_min, k_min + counts[length - 1] - 1


def k_range_eq7(n_sensors: int, length: int) -> tuple[int, int]:
    """The paper's eq. 7 as printed.

    ``(Π_{r=2}^{L−1}(N−r) + 1, Π_{r=2}^{L−1}(N−r) + Π_{r=2}^{L}(N−r))``.

    Empty products are 1 (the usual convention). Equal to :func:`k_range` for
    L = 3; eq. 8 (``K_max = (K_min − 1)(N − L + 1)``) holds identically.
    """
    _check_n(n_sensors)
    if not 1 <= length < n_sensors:
        raise CalibrationError(
            f"k_range_eq7: expected 0 < L < N (eq. 9), got L={length}, N={n_sensors}"
        )
    p_lm1 = math.prod(n_sensors - r for r in range(2, length))
    p_l = math.prod(n_sensors - r for r in range(2, length + 1))
    return p_lm1 + 1, p_lm1 + p_l


def length_of_k(n_sensors: int, k: int) -> int:
    """Path length L of path index ``k`` (N = 5, k = 7 → 3)."""
    _check_n(n_sensors)
    if k < 0:
        raise CalibrationError(f"length_of_k: expected k >= 0, got k={k}")
    first = 0
    for length, count in enumerate(paths_per_length(n_sensors), start=1):
        if k < first + count:
            return length
        first += count
    raise CalibrationError(
        f"length_of_k: k={k} out of range for N={n_sensors} "
        f"(0 <= k < {paths_per_sensor(n_sensors)})"
    )


def _check_n(n_sensors: int) -> None:
    if n_sensors < 2:
        raise CalibrationError(f"expected at least 2 sensors, got N={n_sensors}")


def _check_endpoints(n_sensors: int, source: int, target: int) -> None:
    _check_n(n_sensors)
    for name, v in (("source", source), ("target", target)):
        if not 0 <= v < n_sensors:
            raise CalibrationError(f"{name}={v} is not a sensor index in 0..{n_sensors - 1}")
    if source == target:
        raise CalibrationError(f"source and target are the same sensor ({source})")


def _adjacency(n_sensors: int, edges: Collection[tuple[int, int]] | None) -> list[set[int]]:
    """Undirected adjacency sets; ``None`` means the complete graph."""
    if edges is None:
        return [set(range(n_sensors)) - {i} for i in range(n_sensors)]
    adj: list[set[int]] = [set() for _ in range(n_sensors)]
    for a, b in edges:
        if not (0 <= a < n_sensors and 0 <= b < n_sensors) or a == b:
            raise CalibrationError(
                f"edge ({a}, {b}): expected two distinct sensor indices in 0..{n_sensors - 1}"
            )
        adj[a].add(b)
        adj[b].add(a)
    return adj


def iter_paths(
    n_sensors: int,
    source: int,
    target: int,
    *,
    max_length: int | None = None,
    min_length: int = 1,
    edges: Collection[tuple[int, int]] | None = None,
) -> Iterator[Path]:
    """Lazily yield simple paths in the paper's k order (see :func:`enumerate_paths`)."""
    _check_endpoints(n_sensors, source, target)
    adj = _adjacency(n_sensors, edges)
    top = n_sensors - 1 if max_length is None else min(max_length, n_sensors - 1)
    inner = sorted(set(range(n_sensors)) - {source, target})
    for length in range(max(1, min_length), top + 1):
        # Depth-first over sorted candidates == lexicographic permutations of
        # `inner` taken (length - 1) at a time, filtered to existing edges.
        yield from _walk([source], {source, target}, length - 1, target, inner, adj)


def _walk(
    stack: list[int],
    used: set[int],
    n_mid: int,
    target: int,
    inner: list[int],
    adj: list[set[int]],
) -> Iterator[Path]:
    last = stack[-1]
    if len(stack) - 1 == n_mid:
        if target in adj[last]:
            yield (*stack, target)
        return
    for v in inner:
        if v in used or v not in adj[last]:
            continue
        stack.append(v)
        used.add(v)
        yield from _walk(stack, used, n_mid, target, inner, adj)
        used.discard(v)
        stack.pop()


def enumerate_paths(
    n_sensors: int,
    source: int,
    target: int,
    *,
    max_length: int | None = None,
    edges: Collection[tuple[int, int]] | None = None,
) -> list[Path]:
    """Every simple path from ``source`` to ``target``, ordered as the paper's index k.

    ``max_length`` limits the number of transforms per path; ``edges`` lists the
    sensor pairs that have a pairwise transform (undirected: a pair can be
    matched both ways or inverted); ``None`` means every pair. With the complete
    graph, ``len(result) == paths_per_sensor(N, max_length)`` and
    ``result[k]`` is the paper's path k.
    """
    return list(iter_paths(n_sensors, source, target, max_length=max_length, edges=edges))


def get_sensor_path_sequences(n_sensors: int, length: int, target: int) -> list[Path]:
    """Algorithm 2's ``GetSensorPathSequences(N, L, m)``: all length-L paths 0 → m.

    N = 6, L = 3, m = 4 → (0 1 2 4), (0 1 3 4), (0 1 5 4), (0 2 1 4), ….
    """
    if not 1 <= length < n_sensors:
        raise CalibrationError(f"expected 0 < L < N (eq. 9), got L={length}, N={n_sensors}")
    return list(iter_paths(n_sensors, 0, target, min_length=length, max_length=length))


def get_path_pair_sequences(n_sensors: int, target: int) -> list[Path]:
    """Algorithm 3's ``GetPathPairSequences(N, m)``: 0 ▷ j ▷ m for j ∉ {0, m}, ascending."""
    if n_sensors <= 2 or not 0 < target < n_sensors:
        raise CalibrationError(
            f"GetPathPairSequences: expected N > 2 and 0 < m < N, got N={n_sensors}, m={target}"
        )
    return get_sensor_path_sequences(n_sensors, 2, target)


def path_product(pairwise: npt.ArrayLike, path: Sequence[int]) -> npt.NDArray[np.float64]:
    """(..., 4, 4) product ``tT[p0][p1] · tT[p1][p2] · …`` along ``path``.

    ``pairwise`` is (..., N, N, 4, 4) with ``pairwise[..., i, j] = ⁱT̃ⱼ`` (i_from_j);
    leading dimensions (e.g. Monte Carlo samples) are carried through.
    """
    tt = np.asarray(pairwise, dtype=np.float64)
    if len(path) < 2:
        raise CalibrationError(f"path {tuple(path)}: expected at least two sensors")
    out = tt[..., path[0], path[1], :, :]
    for a, b in itertools.pairwise(path[1:]):
        out = out @ tt[..., a, b, :, :]
    return np.asarray(out, dtype=np.float64)


def derived_transformation(
    pairwise: npt.ArrayLike,
    n: int,
    m: int,
    k: int,
    length: int,
    n_sensors: int,
) -> npt.NDArray[np.float64]:
    """Algorithm 2, ``DerivedTransformation(tT, n, m, k, L, N)`` with the paper's checks.

    Errors when ``n != 0`` or eq. 9 fails (N > 2, 0 < L < N, 0 < m < N) or k is
    out of range. When ``k >= 0`` it has priority over ``L``: a mismatch (e.g.
    N = 5, k = 7, L = 2) issues a ``UserWarning`` and path k (of length 3) is
    used. With ``k < 0`` the first path of length ``L`` is used.
    """
    if n != 0:
        raise CalibrationError(
            f"DerivedTransformation: expected the starting sensor to be 0, got n={n}"
        )
    if n_sensors <= 2 or not 0 < length < n_sensors or not 0 < m < n_sensors:
        raise CalibrationError(
            "DerivedTransformation: expected N > 2, 0 < L < N, 0 < m < N (eq. 9), "
            f"got N={n_sensors}, L={length}, m={m}"
        )
    if k >= 0:
        k_length = length_of_k(n_sensors, k)
        if k_length != length:
            warnings.warn(
                f"DerivedTransformation: k={k} is a path of length {k_length}, not L={length} "
                f"(N={n_sensors}); using path k",
                UserWarning,
                stacklevel=2,
            )
        length = k_length
    else:
        k = k_range(n_sensors, length)[0]
    k_min, k_max = k_range(n_sensors, length)
    if not k_min <= k <= k_max:  # pragma: no cover - guarded by length_of_k
        raise CalibrationError(f"DerivedTransformation: k={k} not in [{k_min}, {k_max}]")
    seqs = get_sensor_path_sequences(n_sensors, length, m)
    return path_product(pairwise, seqs[k - k_min])


def derived_transformation_simple(
    pairwise: npt.ArrayLike, m: int, k: int, n_sensors: int
) -> npt.NDArray[np.float64]:
    """Algorithm 3, ``DerivedTransformationSimple(tT, m, k, N)``: length-2 path k (1 ≤ k ≤ N−2)."""
    if not 1 <= k <= n_sensors - 2:
        raise CalibrationError(
            f"DerivedTransformationSimple: expected 1 <= k <= N-2 = {n_sensors - 2}, got k={k}"
        )
    seqs = get_path_pair_sequences(n_sensors, m)
    return path_product(pairwise, seqs[k - 1])


# --------------------------------------------------------------------------- strategies

PATH_STRATEGIES = ("all", "max-length:L", "length2", "direct", "longest", "n-length3")


def select_paths(
    strategy: str,
    n_sensors: int,
    source: int,
    target: int,
    *,
    edges: Collection[tuple[int, int]] | None = None,
) -> list[Path]:
    """Paths for one of the paper's strategies (section 3.2), k-ordered, edges respected.

    ``all`` — every simple path; ``max-length:L`` — all paths of length ≤ L (the
    paper's compromise is L = 3); ``length2`` — the direct path plus every
    length-2 path (strategy 1, Algorithm 3); ``longest`` — the direct path plus
    one path of the maximum available length (strategy 2; the first in k order);
    ``n-length3`` — the direct path plus N length-3 paths (strategy 3, the first
    N in k order, or all there are; length 2 when N = 3); ``direct`` — the direct
    path only (equivalent to SPW). The direct path appears only if its edge exists.
    """
    name, _, arg = strategy.partition(":")
    if name == "all" and not arg:
        return enumerate_paths(n_sensors, source, target, edges=edges)
    if name == "max-length":
        try:
            limit = int(arg)
        except ValueError:
            raise CalibrationError(
                f"path strategy {strategy!r}: expected max-length:L with an integer L"
            ) from None
        if limit < 1:
            raise CalibrationError(f"path strategy {strategy!r}: expected L >= 1")
        return enumerate_paths(n_sensors, source, target, max_length=limit, edges=edges)
    if name == "direct" and not arg:
        return enumerate_paths(n_sensors, source, target, max_length=1, edges=edges)
    if name == "length2" and not arg:
        return enumerate_paths(n_sensors, source, target, max_length=2, edges=edges)
    if name == "longest" and not arg:
        direct = enumerate_paths(n_sensors, source, target, max_length=1, edges=edges)
        for length in range(n_sensors - 1, 1, -1):
            first = next(
                iter_paths(
                    n_sensors, source, target, min_length=length, max_length=length, edges=edges
                ),
                None,
            )
            if first is not None:
                return [*direct, first]
        return direct
    if name == "n-length3" and not arg:
        direct = enumerate_paths(n_sensors, source, target, max_length=1, edges=edges)
        length = 2 if n_sensors == 3 else 3
        chosen: list[Path] = []
        for p in iter_paths(
            n_sensors, source, target, min_length=length, max_length=length, edges=edges
        ):
            chosen.append(p)
            if len(chosen) == n_sensors:
                break
        return [*direct, *chosen]
    raise CalibrationError(
        f"unknown path strategy {strategy!r}: expected one of {', '.join(PATH_STRATEGIES)}"
    )
