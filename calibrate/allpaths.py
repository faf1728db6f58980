"""Exact sums over all simple transformation paths without enumerating them.

The SVD combine (eq. 14–16) and the translation mean need only
``Σ_paths μ_L · ⁰T̂ⁿᵏ`` — a sum of 4×4 path products (the rotation block sums
the Rᵏ, the translation column sums the tᵏ). That sum is linear in the
products, so dynamic programming over subsets of visited sensors computes it
exactly: ``F[S, v]`` = Σ over simple paths from the source through exactly the
sensor set S (ending at v ∈ S) of their products; ``F[S ∪ {u}, u] += F[S, v]·ᵛT̃ᵤ``.
Paths ending at the target are read off ``F[S, target]`` by ``|S|`` = length.
Cost O(2^(N−1)·N²) 4×4 products instead of O((N−2)!·e) paths; each layer is
one dense matrix product.
"""

from __future__ import annotations

from collections.abc import Callable, Collection

import numpy as np
import numpy.typing as npt

from ballcal.calibrate.combine import combine_svd
from ballcal.calibrate.errors import CalibrationError
from ballcal.calibrate.transforms import homogeneous

Array = npt.NDArray[np.float64]

MAX_DP_SENSORS = 24


def edge_mask(n_sensors: int, edges: Collection[tuple[int, int]] | None) -> npt.NDArray[np.bool_]:
    """(N, N) symmetric boolean adjacency from undirected ``edges`` (None → complete graph)."""
    if edges is None:
        mask = np.ones((n_sensors, n_sensors), dtype=bool)
    else:
        mask = np.zeros((n_sensors, n_sensors), dtype=bool)
        for a, b in edges:
            if not (0 <= a < n_sensors and 0 <= b < n_sensors) or a == b:
                raise CalibrationError(
                    f"edge ({a}, {b}): expected two distinct sensor indices in 0..{n_sensors - 1}"
                )
            mask[a, b] = mask[b, a] = True
    np.fill_diagonal(mask, False)
    return mask


def all_paths_sums(
    pairwise: npt.ArrayLike,
    source: int = 0,
    *,
    max_length: int | None = None,
    edges: Collection[tuple[int, int]] | None = None,
) -> tuple[Array, npt.NDArray[np.float64]]:
    """Per-length sums of all simple-path products from ``source`` to every sensor.

    ``pairwise``: (N, N, 4, 4), ``pairwise[i, j] = ⁱT̃ⱼ`` (i_from_j). Returns
    ``sums`` (N, Lmax, 4, 4) with ``sums[m, L-1] = Σ_{paths source→m of length L}``
    of the products, and ``counts`` (N, Lmax) (float, exact up to 2⁵³) of those
    paths. Row ``source`` is zero. Missing ``edges`` are excluded.
    """
    tt = np.asarray(pairwise, dtype=np.float64)
    if tt.ndim != 4 or tt.shape[0] != tt.shape[1] or tt.shape[2:] != (4, 4):
        raise CalibrationError(f"all-paths DP: expected pairwise (N, N, 4, 4), got {tt.shape}")
    n_sensors = tt.shape[0]
    if n_sensors < 2:
        raise CalibrationError(f"all-paths DP: expected at least 2 sensors, got {n_sensors}")
    if n_sensors > MAX_DP_SENSORS:
        raise CalibrationError(
            f"all-paths DP: {n_sensors} sensors needs 2^{n_sensors - 1} subsets; "
            f"at most {MAX_DP_SENSORS} supported — use max-length:L"
        )
    if not 0 <= source < n_sensors:
        raise CalibrationError(f"all-paths DP: source {source} not in 0..{n_sensors - 1}")
    top = n_sensors - 1 if max_length is None else max(0, min(max_length, n_sensors - 1))
    adj = edge_mask(n_sensors, edges)
    others = np.array([i for i in range(n_sensors) if i != source])
    n = others.size
    # Transforms among the non-source sensors, zero where no edge: (n, 4, n, 4)
    t_vu = tt[np.ix_(others, others)] * adj[np.ix_(others, others)][..., None, None]
    t_flat = np.ascontiguousarray(t_vu.transpose(0, 2, 1, 3)).reshape(n * 4, n * 4)
    t_sv = tt[source, others] * adj[source, others][:, None, None]  # (n, 4, 4)

    sums = np.zeros((n_sensors, max(top, 1), 4, 4))
    counts = np.zeros((n_sensors, max(top, 1)))
    if top == 0:
        return sums, counts
    c_vu = adj[np.ix_(others, others)].astype(np.float64)

    popcount = np.array([bin(m).count("1") for m in range(1 << n)], dtype=np.int64)
    position = np.zeros(1 << n, dtype=np.int64)
    layers: list[npt.NDArray[np.int64]] = []
    for size in range(n + 1):
        masks = np.flatnonzero(popcount == size).astype(np.int64)
        position[masks] = np.arange(masks.size)
        layers.append(masks)

    # Layer 1: masks {v}, F = ˢT̃ᵥ. Layout F[m, i, v, j] = (F[S_m, v])[i, j], so that
    # one layer's step is a single (m·4, n·4) @ (n·4, n·4) product without copies.
    masks = layers[1]
    f = np.zeros((masks.size, 4, n, 4))
    cnt = np.zeros((masks.size, n))
    v_of = np.array([int(m).bit_length() - 1 for m in masks])
    f[np.arange(masks.size), :, v_of, :] = t_sv[v_of]
    cnt[np.arange(masks.size), v_of] = adj[source, others][v_of]
    for length in range(1, top + 1):
        sums[others, length - 1] = f.sum(axis=0).transpose(1, 0, 2)
        counts[others, length - 1] = cnt.sum(axis=0)
        if length == top:
            break
        m_l = masks.size
        # G[m, :, u, :] = Σ_v F[S_m, v] · ᵛT̃ᵤ
        g = (f.reshape(m_l * 4, n * 4) @ t_flat).reshape(m_l, 4, n, 4)
        gc = cnt @ c_vu
        nxt = layers[length + 1]
        f_next = np.zeros((nxt.size, 4, n, 4))
        c_next = np.zeros((nxt.size, n))
        for u in range(n):
            bit = 1 << u
            # every next-layer mask holding u comes from exactly one mask without u
            dest = np.flatnonzero(nxt & bit)
            src = position[nxt[dest] ^ bit]
            f_next[dest, :, u, :] = g[src, :, u, :]
            c_next[dest, u] = gc[src, u]
        f, cnt, masks = f_next, c_next, nxt
    return sums, counts


LengthWeights = str | Callable[[int], float] | None


def length_weight_vector(counts: npt.NDArray[np.float64], length_weights: LengthWeights) -> Array:
    """(..., Lmax) weight per single path of each length.

    ``None``/``"uniform"``: every path weighs 1 (the paper); ``"per-length"``:
    each length class weighs 1 in total (1 / count); a callable ``L -> w``
    gives the weight of one path of length L.
    """
    c = np.asarray(counts, dtype=np.float64)
    lengths = np.arange(1, c.shape[-1] + 1)
    if length_weights is None or length_weights == "uniform":
        return np.ones_like(c)
    if length_weights == "per-length":
        return np.asarray(np.where(c > 0, 1.0 / np.where(c > 0, c, 1.0), 0.0), dtype=np.float64)
    if callable(length_weights):
        w = np.array([float(length_weights(int(L))) for L in lengths])
        if not np.all(np.isfinite(w)) or np.any(w < 0):
            raise CalibrationError("length weights must be finite and non-negative")
        return np.broadcast_to(w, c.shape).copy()
    raise CalibrationError(
        f"unknown length weighting {length_weights!r}: expected 'uniform', 'per-length' "
        "or a function of the path length"
    )


def combine_all_paths(
    pairwise: npt.ArrayLike,
    source: int = 0,
    *,
    max_length: int | None = None,
    edges: Collection[tuple[int, int]] | None = None,
    length_weights: LengthWeights = None,
) -> tuple[Array, npt.NDArray[np.float64]]:
    """SVD-combined (eq. 14–16) transform over all simple paths source → m, for every m.

    Returns ``source_from`` (N, 4, 4) (identity at ``source``; NaN rows where
    no path exists) and ``n_paths`` (N,). Equal to enumerating every path,
    multiplying and calling ``combine_svd``/``combine_translations`` with
    weights ``length_weights(L)``.
    """
    sums, counts = all_paths_sums(pairwise, source, max_length=max_length, edges=edges)
    w = length_weight_vector(counts, length_weights)
    total = np.einsum("ml,ml->m", w, counts)
    summed = np.einsum("ml,mlij->mij", w, sums)
    n_sensors = sums.shape[0]
    out = np.full((n_sensors, 4, 4), np.nan)
    ok = total > 0
    if ok.any():
        rot = combine_svd(summed[ok, None, :3, :3])
        out[ok] = homogeneous(rot, summed[ok, :3, 3] / total[ok, None])
    out[source] = np.eye(4)
    return out, counts.sum(axis=1)
