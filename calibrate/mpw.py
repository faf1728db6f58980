"""Multi-pairwise (MPW) estimates: COMBINE over transformation paths (section 3.2, Algorithm 1)."""

from __future__ import annotations

from collections.abc import Collection
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ballcal.calibrate.allpaths import LengthWeights, combine_all_paths, length_weight_vector
from ballcal.calibrate.combine import COMBINE_METHODS, combine_transforms
from ballcal.calibrate.errors import CalibrationError
from ballcal.calibrate.paths import path_product, select_paths

Array = npt.NDArray[np.float64]

MAX_ENUMERATED_PATHS = 250_000
"""Per target sensor; above it, non-linear combines (euler, quaternion) are refused."""


@dataclass(frozen=True, eq=False)
class MpwEstimate:
    """``source_from`` (N, 4, 4) combined transforms (identity at the source, NaN where no
    path exists), ``n_paths`` (N,) paths combined per sensor, and ``exact_dp`` —
    whether the all-paths dynamic programme was used instead of enumeration."""

    source_from: Array
    n_paths: npt.NDArray[np.float64]
    exact_dp: bool


def _dp_limit(strategy: str) -> int | bool | None:
    """Max length for DP-able strategies (None = all), or False when not DP-able."""
    name, _, arg = strategy.partition(":")
    if name == "all" and not arg:
        return None
    if name == "max-length":
        try:
            limit = int(arg)
        except ValueError:
            return False
        return limit if limit >= 1 else False  # enumeration then raises the clear error
    if name in ("direct", "length2") and not arg:
        return 1 if name == "direct" else 2
    return False


def mpw_estimates(
    pairwise: npt.ArrayLike,
    source: int = 0,
    *,
    strategy: str = "all",
    combine: str = "svd",
    edges: Collection[tuple[int, int]] | None = None,
    length_weights: LengthWeights = None,
    max_enumerated_paths: int = MAX_ENUMERATED_PATHS,
) -> MpwEstimate:
    """⁰T̂ₘ for every sensor m by COMBINE over the paths chosen by ``strategy``.

    ``pairwise``: (N, N, 4, 4) with ``pairwise[i, j] = ⁱT̃ⱼ``; entries for
    missing ``edges`` are ignored. With ``combine="svd"`` and a strategy that
    is "all paths up to some length" the exact DP of :mod:`calibrate.allpaths`
    is used (any N ≤ 24); otherwise paths are enumerated, at most
    ``max_enumerated_paths`` per sensor.
    """
    tt = np.asarray(pairwise, dtype=np.float64)
    if combine not in COMBINE_METHODS:
        raise CalibrationError(
            f"unknown combine method {combine!r}: expected one of {', '.join(COMBINE_METHODS)}"
        )
    n_sensors = tt.shape[0]
    limit = _dp_limit(strategy)
    if combine == "svd" and limit is not False:
        out, n_paths = combine_all_paths(
            tt,
            source,
            max_length=None if limit is None else int(limit),
            edges=edges,
            length_weights=length_weights,
        )
        return MpwEstimate(out, n_paths, True)
    out = np.full((n_sensors, 4, 4), np.nan)
    out[source] = np.eye(4)
    n_paths = np.zeros(n_sensors)
    for m in range(n_sensors):
        if m == source:
            continue
        paths = select_paths(strategy, n_sensors, source, m, edges=edges)
        if len(paths) > max_enumerated_paths:
            raise CalibrationError(
                f"MPW: {len(paths)} paths to sensor {m} with strategy {strategy!r} exceed "
                f"{max_enumerated_paths}; use --combine svd (exact all-paths DP) or max-length:L"
            )
        if not paths:
            continue
        prods = np.array([path_product(tt, p) for p in paths])
        lengths = np.array([len(p) - 1 for p in paths])
        counts = np.bincount(lengths, minlength=n_sensors)[1:].astype(np.float64)
        per_len = length_weight_vector(counts, length_weights)
        w = per_len[lengths - 1]
        if w.sum() <= 0:
            continue
        out[m] = combine_transforms(prods, w, combine)
        n_paths[m] = len(paths)
    return MpwEstimate(out, n_paths, False)


def algorithm1(pairwise: npt.ArrayLike, combine: str = "svd") -> Array:
    """The paper's Algorithm 1 verbatim (after matching): for m = 1…N−1,
    ``Tp[0][m][0] = tT[0][m]``, ``Tp[0][m][k] = DerivedTransformation(tT, 0, m, k, 2, N)``
    for k = 1…N−2, ``hT[0][m] = MeanTransformation(Tp[0][m][:])``.

    ``pairwise``: (N, N, 4, 4) complete ``tT``. Returns (N, 4, 4) ``hT[0]``
    (identity at 0). Same as ``mpw_estimates(..., strategy="length2")`` on a
    complete graph; kept as the reference implementation of the paper's text.
    """
    from ballcal.calibrate.paths import derived_transformation

    tt = np.asarray(pairwise, dtype=np.float64)
    n_sensors = tt.shape[0]
    out = np.tile(np.eye(4), (n_sensors, 1, 1))
    for m in range(1, n_sensors):
        tp = [tt[0, m]] + [
            derived_transformation(tt, 0, m, k, 2, n_sensors) for k in range(1, n_sensors - 1)
        ]
        out[m] = combine_transforms(np.array(tp), None, combine)
    return out
