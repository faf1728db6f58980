"""Per-sensor ball-centre tracks and their association by timestamps."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from calibrate.errors import CalibrationError

ASSOCIATION_MODES = ("stamps", "frame-index")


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
        order = np.argsort(stamps, kind="stable")
        object.__setattr__(self, "stamps_ns", stamps.astype(np.int64)[order])
        object.__setattr__(self, "centres_m", centres[order])
        object.__setattr__(self, "covariances_m2", None if cov is None else cov[order])
        object.__setattr__(self, "frame_index", None if fidx is None else fidx[order])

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
    increasing time of ``a``.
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
