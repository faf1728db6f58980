"""Per-sensor ball-centre tracks and their association by timestamps."""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import numpy as np
import numpy.typing as npt

from ballcal.calibrate.errors import CalibrationError

ASSOCIATION_MODES = ("stamps", "frame-index", "interpolate")
MAX_INTERP_GAP_NS = 200_000_000
"""Longest gap interpolated over by default (a sparse track's median period is no guide)."""


@dataclass(frozen=True, eq=False)
class CentreTrack:
    """One sensor's detected ball centres, in the sensor's own frame.

    ``stamps_ns``: (N,) int64 source timestamps in nanoseconds;
    ``centres_m``: (N, 3) ball centres in metres, sensor frame;
    ``covariances_m2``: (N, 3, 3) centre covariances in m², or ``None``;
    ``frame_index``: (N,) frame indices (for rigs with a shared frame counter), or ``None``.
    Construction validates shapes and finiteness and sorts by stamp.
    """

    sensor: str
    stamps_ns: npt.NDArray[np.int64]
    centres_m: npt.NDArray[np.float64]
    covariances_m2: npt.NDArray[np.float64] | None = None
    frame_index: npt.NDArray[np.int64] | None = None
    alt_centres_m: npt.NDArray[np.float64] | None = None
    """2D LiDAR: (N, 3) the other hemisphere hypothesis of each centre (mirrored across
    the scan plane), resolved by :func:`calibrate.hemisphere.resolve_hemispheres`."""
    alt_covariances_m2: npt.NDArray[np.float64] | None = None

    def __post_init__(self) -> None:
        name = self.sensor
        stamps = np.asarray(self.stamps_ns)
        if stamps.ndim != 1 or not np.issubdtype(stamps.dtype, np.integer):
            raise CalibrationError(
                f"track {name!r}: stamps_ns must be a 1-D integer array (ns), "
                f"got shape {stamps.shape} dtype {stamps.dtype}"
            )
        n = stamps.shape[0]
        centres = np.asarray(self.centres_m, dtype=np.float64)
        if centres.shape != (n, 3):
            raise CalibrationError(
                f"track {name!r}: centres_m must have shape ({n}, 3) to match stamps_ns, "
                f"got {centres.shape}"
            )
        if not np.all(np.isfinite(centres)):
            bad = int(np.flatnonzero(~np.isfinite(centres).all(axis=1))[0])
            raise CalibrationError(f"track {name!r}: centres_m[{bad}] is NaN or inf")
        cov = None
        if self.covariances_m2 is not None:
            cov = np.asarray(self.covariances_m2, dtype=np.float64)
            if cov.shape != (n, 3, 3):
                raise CalibrationError(
                    f"track {name!r}: covariances_m2 must have shape ({n}, 3, 3), got {cov.shape}"
                )
            if not np.all(np.isfinite(cov)):
                raise CalibrationError(f"track {name!r}: covariances_m2 contain NaN or inf")
        fidx = None
        if self.frame_index is not None:
            fidx = np.asarray(self.frame_index, dtype=np.int64)
            if fidx.shape != (n,):
                raise CalibrationError(
                    f"track {name!r}: frame_index must have shape ({n},), got {fidx.shape}"
                )
        alt = alt_cov = None
        if self.alt_centres_m is not None or self.alt_covariances_m2 is not None:
            alt = np.asarray(self.alt_centres_m, dtype=np.float64)
            alt_cov = np.asarray(self.alt_covariances_m2, dtype=np.float64)
            if alt.shape != (n, 3) or alt_cov.shape != (n, 3, 3):
                raise CalibrationError(
                    f"track {name!r}: alt_centres_m / alt_covariances_m2 must have shapes "
                    f"({n}, 3) / ({n}, 3, 3), got {alt.shape} / {alt_cov.shape}"
                )
            if not (np.all(np.isfinite(alt)) and np.all(np.isfinite(alt_cov))):
                raise CalibrationError(f"track {name!r}: alternative centres contain NaN or inf")
        order = np.argsort(stamps, kind="stable")
        object.__setattr__(self, "stamps_ns", stamps.astype(np.int64)[order])
        object.__setattr__(self, "centres_m", centres[order])
        object.__setattr__(self, "covariances_m2", None if cov is None else cov[order])
        object.__setattr__(self, "frame_index", None if fidx is None else fidx[order])
        object.__setattr__(self, "alt_centres_m", None if alt is None else alt[order])
        object.__setattr__(self, "alt_covariances_m2", None if alt_cov is None else alt_cov[order])

    def __len__(self) -> int:
        return int(self.stamps_ns.shape[0])


def associate(
    a: CentreTrack,
    b: CentreTrack,
    *,
    tolerance_ns: int = 5_000_000,
    mode: str = "stamps",
) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """Index pairs ``(ia, ib)`` of common samples of two tracks.

    ``mode="stamps"``: mutual nearest neighbours in time with ``|Δt| ≤ tolerance_ns``
    (one-to-one; equal stamps always match). ``mode="frame-index"``: equal
    ``frame_index`` (both tracks need one; first occurrence wins). Pairs are in
    increasing time of ``a``. (``mode="interpolate"`` needs :func:`associate_points`.)
    """
    if mode == "frame-index":
        if a.frame_index is None or b.frame_index is None:
            missing = a.sensor if a.frame_index is None else b.sensor
            raise CalibrationError(
                f"association by frame index: track {missing!r} has no frame_index"
            )
        _, ia, ib = np.intersect1d(a.frame_index, b.frame_index, return_indices=True)
        order = np.argsort(ia)
        return ia[order].astype(np.intp), ib[order].astype(np.intp)
    if mode == "interpolate":
        raise CalibrationError("associate: mode 'interpolate' yields points; use associate_points")
    if mode != "stamps":
        raise CalibrationError(
            f"unknown association mode {mode!r}: expected one of {', '.join(ASSOCIATION_MODES)}"
        )
    if tolerance_ns < 0:
        raise CalibrationError(f"tolerance_ns must be >= 0, got {tolerance_ns}")
    ta, tb = a.stamps_ns, b.stamps_ns
    empty = np.zeros(0, dtype=np.intp)
    if len(ta) == 0 or len(tb) == 0:
        return empty, empty
    nb_of_a = _nearest(ta, tb)
    na_of_b = _nearest(tb, ta)
    ia = np.arange(len(ta))
    mutual = na_of_b[nb_of_a] == ia
    close = np.abs(ta - tb[nb_of_a]) <= tolerance_ns
    keep = mutual & close
    return ia[keep].astype(np.intp), nb_of_a[keep].astype(np.intp)


def _nearest(
    query: npt.NDArray[np.int64], sorted_ref: npt.NDArray[np.int64]
) -> npt.NDArray[np.intp]:
    """Index into ``sorted_ref`` of the nearest stamp to each ``query`` stamp (ties → earlier)."""
    hi = np.clip(np.searchsorted(sorted_ref, query), 1, len(sorted_ref) - 1)
    lo = hi - 1
    if len(sorted_ref) == 1:
        return np.zeros(len(query), dtype=np.intp)
    pick_hi = np.abs(sorted_ref[hi] - query) < np.abs(query - sorted_ref[lo])
    return np.where(pick_hi, hi, lo).astype(np.intp)


@dataclass(frozen=True, eq=False)
class Association:
    """Common samples of two tracks ``a`` and ``b``, as point arrays.

    ``index_a``: (n,) samples of ``a`` used (its points are taken as they are);
    ``index_b``: (n,) the nearest sample of ``b`` in time; ``stamps_ns``: (n,)
    stamps of ``a``; ``points_a_m``/``points_b_m``: (n, 3) metres in each
    sensor's frame (``b`` linearly interpolated to ``a``'s stamps where
    ``interpolated``); ``cov_a_m2``/``cov_b_m2``: (n, 3, 3) or ``None``.
    """

    index_a: npt.NDArray[np.intp]
    index_b: npt.NDArray[np.intp]
    stamps_ns: npt.NDArray[np.int64]
    points_a_m: npt.NDArray[np.float64]
    points_b_m: npt.NDArray[np.float64]
    cov_a_m2: npt.NDArray[np.float64] | None
    cov_b_m2: npt.NDArray[np.float64] | None
    interpolated: npt.NDArray[np.bool_]

    def __len__(self) -> int:
        return int(self.index_a.size)


def associate_points(
    a: CentreTrack,
    b: CentreTrack,
    *,
    tolerance_ns: int = 5_000_000,
    mode: str = "stamps",
    max_gap_ns: int | None = None,
) -> Association:
    """Common samples of ``a`` and ``b`` as point arrays (see :class:`Association`).

    ``mode="stamps"``/``"frame-index"``: as :func:`associate`. ``mode="interpolate"``
    (unsynchronised sensors, e.g. 25 Hz and 30 Hz): a sample of ``b`` within
    ``tolerance_ns`` of an ``a`` stamp is used as it is; otherwise ``b`` is
    interpolated linearly between the two samples bracketing the stamp when
    they are at most ``max_gap_ns`` apart (default 2.5 × the median period of
    ``b``, so one missed detection is bridged, and at most ``MAX_INTERP_GAP_NS``).
    Covariances are interpolated as ``(1−α)²Σ₀ + α²Σ₁``.
    """
    if mode != "interpolate":
        ia, ib = associate(a, b, tolerance_ns=tolerance_ns, mode=mode)
        return Association(
            index_a=ia,
            index_b=ib,
            stamps_ns=a.stamps_ns[ia],
            points_a_m=a.centres_m[ia],
            points_b_m=b.centres_m[ib],
            cov_a_m2=None if a.covariances_m2 is None else a.covariances_m2[ia],
            cov_b_m2=None if b.covariances_m2 is None else b.covariances_m2[ib],
            interpolated=np.zeros(ia.size, dtype=bool),
        )
    if tolerance_ns < 0:
        raise CalibrationError(f"tolerance_ns must be >= 0, got {tolerance_ns}")
    ta, tb = a.stamps_ns, b.stamps_ns
    if len(ta) == 0 or len(tb) < 2:
        return associate_points(a, b, tolerance_ns=tolerance_ns, mode="stamps")
    if max_gap_ns is None:
        gap = min(int(2.5 * float(np.median(np.diff(tb)))), MAX_INTERP_GAP_NS)
    else:
        gap = int(max_gap_ns)
    near = _nearest(ta, tb)
    exact = np.abs(ta - tb[near]) <= tolerance_ns
    hi = np.searchsorted(tb, ta, side="left")
    inside = (hi > 0) & (hi < len(tb))
    hi_c = np.clip(hi, 1, len(tb) - 1)
    lo_c = hi_c - 1
    span = tb[hi_c] - tb[lo_c]
    bracket = inside & (span > 0) & (span <= gap)
    keep = exact | bracket
    idx = np.flatnonzero(keep)
    use_interp = ~exact[idx]
    alpha = np.zeros(idx.size)
    sel = idx[use_interp]
    alpha[use_interp] = (ta[sel] - tb[lo_c[sel]]) / span[sel]
    pts = b.centres_m[near[idx]].copy()
    lo, hi_i = lo_c[sel], hi_c[sel]
    al = alpha[use_interp][:, None]
    pts[use_interp] = (1.0 - al) * b.centres_m[lo] + al * b.centres_m[hi_i]
    cov_b = None
    if b.covariances_m2 is not None:
        cov_b = b.covariances_m2[near[idx]].copy()
        a3 = al[:, :, None]
        cov_b[use_interp] = (1.0 - a3) ** 2 * b.covariances_m2[lo] + a3**2 * b.covariances_m2[hi_i]
    return Association(
        index_a=cast(npt.NDArray[np.intp], idx.astype(np.intp)),
        index_b=near[idx],
        stamps_ns=ta[idx],
        points_a_m=a.centres_m[idx],
        points_b_m=pts,
        cov_a_m2=None if a.covariances_m2 is None else a.covariances_m2[idx],
        cov_b_m2=cov_b,
        interpolated=use_interp,
    )


def shifted(track: CentreTrack, offset_ns: int) -> CentreTrack:
    """The track with ``offset_ns`` subtracted from every stamp (clock correction)."""
    return CentreTrack(
        sensor=track.sensor,
        stamps_ns=track.stamps_ns - np.int64(offset_ns),
        centres_m=track.centres_m,
        covariances_m2=track.covariances_m2,
        frame_index=track.frame_index,
    )


@dataclass(frozen=True, eq=False)
class TimeOffset:
    """Estimated clock offset of a sensor against the reference.

    ``offset_ns``: the sensor's stamps are late by this much (true time =
    stamp − offset); ``cost_m``: median residual distance (m) of the rigid fit
    at the best offset; ``offsets_ns``/``costs_m``: the scanned grid.
    """

    offset_ns: int
    cost_m: float
    offsets_ns: npt.NDArray[np.int64]
    costs_m: npt.NDArray[np.float64]
    identifiable: bool = True
    """False when the cost curve is flat or has another local minimum within 50 %
    of the best (slow ball or detection noise dominating): do not correct."""


def estimate_time_offset(
    reference: CentreTrack,
    other: CentreTrack,
    *,
    max_offset_ns: int = 100_000_000,
    step_ns: int = 2_000_000,
    min_points: int = 10,
) -> TimeOffset:
    """Clock offset of ``other`` against ``reference`` from the moving ball.

    For each candidate offset on a grid over ``±max_offset_ns``, ``other`` is
    interpolated to the reference stamps and fitted rigidly (SPW); the cost is
    the median point distance (robust to outliers). The minimum is refined by
    a parabola through its neighbours. Needs a ball moving fast compared with
    the detection noise (the displacement over the offset must show): the
    result is flagged not ``identifiable`` when the curve does not rise by 30 %
    towards both ends of the search or has another local minimum within 50 %
    of the best.
    """
    from ballcal.calibrate.spw import fit_pairwise, point_distances_m

    if step_ns <= 0 or max_offset_ns < 0:
        raise CalibrationError(
            f"time offset search: expected step_ns > 0 and max_offset_ns >= 0, "
            f"got {step_ns} and {max_offset_ns}"
        )
    grid = np.arange(-max_offset_ns, max_offset_ns + 1, step_ns, dtype=np.int64)
    costs = np.full(grid.size, np.inf)
    for i, off in enumerate(grid):
        # tolerance 0: always interpolate, so no offset gets exact (noisier) samples
        assoc = associate_points(
            reference, shifted(other, int(off)), tolerance_ns=0, mode="interpolate"
        )
        if len(assoc) < min_points:
            continue
        try:
            fit = fit_pairwise(assoc.points_a_m, assoc.points_b_m, min_conditioning=0.0)
        except CalibrationError:
            continue
        costs[i] = float(
            np.median(point_distances_m(fit.a_from_b, assoc.points_a_m, assoc.points_b_m))
        )
    if not np.isfinite(costs).any():
        raise CalibrationError(
            f"time offset {other.sensor!r} vs {reference.sensor!r}: fewer than {min_points} "
            f"common samples at every offset within ±{max_offset_ns / 1e6:g} ms"
        )
    k = int(np.argmin(costs))
    c_min = float(costs[k])
    finite = np.flatnonzero(np.isfinite(costs))
    rises = bool(costs[finite[0]] >= 1.3 * c_min and costs[finite[-1]] >= 1.3 * c_min)
    local = [
        i
        for i in range(1, grid.size - 1)
        if costs[i] < costs[i - 1] and costs[i] < costs[i + 1] and abs(i - k) > 2
    ]
    unique = all(costs[i] >= 1.5 * c_min for i in local)
    best = float(grid[k])
    if 0 < k < grid.size - 1 and np.isfinite(costs[k - 1]) and np.isfinite(costs[k + 1]):
        c0, c1, c2 = costs[k - 1], costs[k], costs[k + 1]
        denom = c0 - 2.0 * c1 + c2
        if denom > 0:
            best += 0.5 * step_ns * (c0 - c2) / denom
    return TimeOffset(
        offset_ns=round(best),
        cost_m=c_min,
        offsets_ns=grid,
        costs_m=costs,
        identifiable=rises and unique,
    )
