"""The 2D LiDAR hemisphere ambiguity: which side of the scan plane the ball was on.

A planar scanner sees the circle where its plane cuts the ball, which fixes the centre
up to a mirror image across the plane (Santos et al. 2020, section 6, name it an open
problem). Each detection carries both hypotheses, ``above`` (+z, the track's
``centres_m``) and ``below`` (``alt_centres_m``). :func:`resolve_hemispheres` chooses
with the ball track the other sensors see, in the reference frame:

1. each detection is paired with the reference track interpolated at its stamp;
2. a start from the scan-plane coordinates alone (unambiguous): the sensor's in-plane
   axes by linear least squares against the track, its normal their cross product (a
   rotation, never a mirror), the normal's offset the one that best explains the
   heights ``|h|``, and each detection's side the sign of its height; then a rigid fit
   (Arun) of the chosen hypotheses to the track alternates with choosing, per
   detection, the hypothesis nearer the track under that pose, until nothing changes.
   The uniform starts (all above, all below) are tried too; the lowest mean squared
   distance wins;
3. track continuity: the height is continuous, so the detections are cut into passes
   only where the ball can have crossed the plane between two consecutive detections
   (``h₁ + h₂ <= max_speed · Δt + 2 (σ₁ + σ₂)``) or the track has a gap; every
   detection of a pass takes the side its summed log-likelihood ratio prefers, so a
   single ambiguous detection cannot flip alone.

The report says how many were placed on each side and how sure: a pass's margin is its
log-likelihood ratio, ``decided`` counts the detections in passes with a margin of at
least 9 (3 σ).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from ballcal.calibrate.errors import CalibrationError
from ballcal.calibrate.spw import fit_pairwise
from ballcal.calibrate.tracks import CentreTrack

Array = npt.NDArray[np.float64]

DECIDED_LLR = 9.0
"""A pass whose log-likelihood ratio exceeds this (3σ) counts as decided."""


@dataclass(frozen=True)
class HemisphereReport:
    """What :func:`resolve_hemispheres` chose for one sensor."""

    sensor: str
    above: int
    below: int
    dropped: int
    """Detections without the reference track at their stamp (left out)."""
    passes: int
    decided: int
    """Detections in passes decided by a log-likelihood ratio of at least 9."""
    median_residual_mm: float

    def describe(self) -> str:
        n = self.above + self.below
        return (
            f"{self.sensor}: hemisphere chosen by the other sensors' ball track: {self.above} "
            f"above / {self.below} below the scan plane over {self.passes} passes, "
            f"{self.decided} of {n} decided by > 3 sigma"
            + (f", {self.dropped} without the track left out" if self.dropped else "")
            + f" (median residual {self.median_residual_mm:.1f} mm)"
        )


def ball_track_at(
    stamps_ns: npt.NDArray[np.int64],
    tracks: Sequence[tuple[npt.NDArray[np.int64], Array, float]],
    *,
    max_gap_ns: int = 150_000_000,
) -> tuple[Array, npt.NDArray[np.bool_]]:
    """The ball centre (reference frame) at each of ``stamps_ns`` (N,) from other sensors'
    tracks ``(stamps (M,) sorted, centres in the reference frame (M, 3), weight)``: each
    track interpolated linearly between samples at most ``max_gap_ns`` apart, the tracks
    averaged with their weights. Returns ``(points (N, 3), found (N,))``."""
    acc = np.zeros((stamps_ns.size, 3))
    wsum = np.zeros(stamps_ns.size)
    for ts, pts, w in tracks:
        if ts.size < 2:
            continue
        hi = np.clip(np.searchsorted(ts, stamps_ns), 1, ts.size - 1)
        lo = hi - 1
        span = (ts[hi] - ts[lo]).astype(np.float64)
        ok = (stamps_ns >= ts[0]) & (stamps_ns <= ts[-1]) & (span > 0) & (span <= max_gap_ns)
        lam = np.where(ok, (stamps_ns - ts[lo]) / np.where(span > 0, span, 1.0), 0.0)
        q = (1 - lam)[:, None] * pts[lo] + lam[:, None] * pts[hi]
        acc[ok] += w * q[ok]
        wsum[ok] += w
    found = wsum > 0
    out = np.zeros_like(acc)
    out[found] = acc[found] / wsum[found, None]
    return out, found


def _plane_start(a: Array, q: Array) -> npt.NDArray[np.bool_] | None:
    """Sides from the scan-plane coordinates alone, which have no ambiguity: the first two
    rows of ``sensor_from_ref`` by linear least squares of ``(x, y)`` on the reference
    points, made orthonormal, the third their cross product (so no mirror image), its
    offset the one that best gives ``|z| = h``; then each side is the sign of ``z``."""
    n = a.shape[0]
    if n < 6:
        return None
    design = np.c_[q, np.ones(n)]
    try:
        coef, *_ = np.linalg.lstsq(design, a[:, :2], rcond=None)
    except np.linalg.LinAlgError:
        return None
    rows = coef[:3].T  # (2, 3)
    u, _, vt = np.linalg.svd(rows, full_matrices=False)
    rows = u @ vt
    r3 = np.cross(rows[0], rows[1])
    z0 = q @ r3
    h = np.abs(a[:, 2])
    grid = np.linspace(-(np.abs(z0).max() + 1.0), np.abs(z0).max() + 1.0, 2001)
    cost = [float(np.sum((np.abs(z0 + g) - h) ** 2)) for g in grid]
    tz = float(grid[int(np.argmin(cost))])
    return np.asarray(z0 + tz >= 0, dtype=bool)


def resolve_hemispheres(
    track: CentreTrack,
    ref_points_m: Array,
    ref_found: npt.NDArray[np.bool_],
    *,
    max_gap_ns: int = 150_000_000,
    min_points: int = 6,
    max_speed_m_s: float = 2.0,
) -> tuple[CentreTrack, HemisphereReport, Array]:
    """Choose a hemisphere per detection of a 2D LiDAR track (module doc).

    ``track``: ``centres_m`` the above-the-plane hypotheses, ``alt_centres_m`` the below
    ones (sensor frame, both with covariances); ``ref_points_m`` (N, 3) / ``ref_found``
    (N,): the ball in the reference frame at the track's stamps from the other sensors
    (:func:`ball_track_at`). Returns ``(the chosen track (detections without the
    reference track left out), the report, the rigid ref_from_sensor (4, 4) of the final
    fit)``. Raises :class:`CalibrationError` when fewer than ``min_points`` detections
    meet the reference track. ``max_speed_m_s``: the fastest the ball moves across the
    plane (for the continuity rule).
    """
    n = len(track)
    alt_centres_m, alt_covariances_m2 = track.alt_centres_m, track.alt_covariances_m2
    cov_a = track.covariances_m2
    if alt_centres_m is None or alt_covariances_m2 is None or cov_a is None:
        raise CalibrationError(
            f"{track.sensor}: a 2D LiDAR track needs both hypotheses with covariances"
        )
    if ref_points_m.shape != (n, 3) or ref_found.shape != (n,):
        raise CalibrationError(f"{track.sensor}: the reference track does not match the track")
    q, ok = ref_points_m, ref_found
    if int(ok.sum()) < min_points:
        raise CalibrationError(
            f"{track.sensor}: {int(ok.sum())} detections meet the other sensors' ball track "
            f"(need {min_points}); the hemisphere cannot be chosen"
        )
    a, b, qv = track.centres_m[ok], alt_centres_m[ok], q[ok]
    starts = [np.full(a.shape[0], True), np.full(a.shape[0], False)]
    plane = _plane_start(a, qv)
    if plane is not None:
        starts.insert(0, plane)
    best: tuple[float, npt.NDArray[np.bool_], Array] | None = None
    for start in starts:
        above = start.copy()
        pose = np.eye(4)
        for _ in range(20):
            chosen = np.where(above[:, None], a, b)
            try:
                pose = fit_pairwise(qv, chosen, label=f"{track.sensor} hemisphere").a_from_b
            except CalibrationError:
                break
            da = np.linalg.norm(qv - (a @ pose[:3, :3].T + pose[:3, 3]), axis=1)
            db = np.linalg.norm(qv - (b @ pose[:3, :3].T + pose[:3, 3]), axis=1)
            new = da <= db
            if np.array_equal(new, above):
                break
            above = new
        chosen = np.where(above[:, None], a, b)
        res = np.linalg.norm(qv - (chosen @ pose[:3, :3].T + pose[:3, 3]), axis=1)
        cost = float(np.mean(res**2))  # a wrong side costs (2h)²: the mean sees it
        if best is None or cost < best[0]:
            best = (cost, above, pose)
    assert best is not None
    _, above, pose = best
    # log-likelihood ratio per detection (isotropic, its scale from the residuals)
    rot, t = pose[:3, :3], pose[:3, 3]
    ea = qv - (a @ rot.T + t)
    eb = qv - (b @ rot.T + t)
    chosen = np.where(above[:, None], a, b)
    s2 = float(np.median(np.sum((qv - (chosen @ rot.T + t)) ** 2, axis=1))) / 3.0 + 1e-8
    cov_ok = cov_a[ok]
    llr = (np.sum(eb**2, axis=1) - np.sum(ea**2, axis=1)) / (2.0 * s2)  # > 0: above
    # passes: the height is continuous, so the side can change between two consecutive
    # detections only if the ball can have crossed the plane in between
    # (h₁ + h₂ within max_speed · Δt + 2 (σ₁ + σ₂)), or across a gap in the track
    h = np.abs(a[:, 2])
    sd_h = np.sqrt(np.maximum(cov_ok[:, 2, 2], 0.0))
    stamps = track.stamps_ns[ok]
    dt_s = np.diff(stamps) * 1e-9
    crossing = h[1:] + h[:-1] <= max_speed_m_s * dt_s + 2.0 * (sd_h[1:] + sd_h[:-1])
    cut = np.zeros(a.shape[0], dtype=bool)
    cut[1:] = (np.diff(stamps) > max_gap_ns) | crossing
    pass_id = np.cumsum(cut)
    side = np.zeros(a.shape[0], dtype=bool)
    decided = 0
    for k in np.unique(pass_id):
        mine = pass_id == k
        total = float(llr[mine].sum())
        side[mine] = total >= 0
        if abs(total) >= DECIDED_LLR:
            decided += int(mine.sum())
    final = np.where(side[:, None], a, b)
    final_cov = np.where(side[:, None, None], cov_ok, alt_covariances_m2[ok])
    res = np.linalg.norm(qv - (final @ rot.T + t), axis=1)
    chosen_track = CentreTrack(
        sensor=track.sensor,
        stamps_ns=stamps,
        centres_m=final,
        covariances_m2=final_cov,
        frame_index=None if track.frame_index is None else track.frame_index[ok],
    )
    report = HemisphereReport(
        sensor=track.sensor,
        above=int(side.sum()),
        below=int((~side).sum()),
        dropped=int((~ok).sum()),
        passes=int(np.unique(pass_id).size),
        decided=decided,
        median_residual_mm=1e3 * float(np.median(res)),
    )
    return chosen_track, report, pose
