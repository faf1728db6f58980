"""The 2D LiDAR hemisphere ambiguity: which side of the scan plane the ball was on.

A planar scanner sees the circle where its plane cuts the ball, which fixes the centre
up to a mirror image across the plane (Santos et al. 2020, section 6, name it an open
problem). Each detection carries both hypotheses, ``above`` (+z, the track's
``centres_m``) and ``below`` (``alt_centres_m``). :func:`resolve_hemispheres` chooses
with the ball track the other sensors see, in the reference frame:

1. each detection is paired with the reference track interpolated at its stamp;
2. the sensor's pose is *estimated* from what has no ambiguity, the in-plane centre
   ``(x, y)`` and the height's magnitude: a robust weighted least squares
   (:func:`fit_scan_pose`) of the cut circle ``(x, y, ρ̂)`` the detector fitted against
   the track mapped into the sensor, ``(p_x, p_y, √(r² − p_z²))`` (the joint solve's
   model, :mod:`calibrate.joint_scan`), whitened by the fit's covariance plus the
   track's noise; without the ball radius, of ``(x, y, |h|)`` against
   ``(p_x, p_y, |p_z|)``, each over its 1σ. No side is chosen while fitting, so no
   combination of wrong sides can fit better than the truth. Starts: the
   scan-plane start (the in-plane axes by linear least squares against the track, the
   normal their cross product, a rotation and never a mirror, its offset the one
   that best explains ``|h|``), the rigid fits (Arun) of the centres put on the plane
   and of the all-above and all-below hypotheses, and the best of a search over the
   plane's normal (600 directions; per direction the in-plane pose by 2D Procrustes
   and the offset from ``|h|``); the lowest robust cost wins. Another minimum that
   puts detections off the plane on other sides and fits within a log-likelihood of
   9 of the best means the data cannot tell them apart: the choice is refused
   (a ``CalibrationError`` naming the sensor; the 2D LiDAR is left out), never
   guessed. Each detection's evidence for a
   side is then the log-likelihood ratio of its two hypotheses against the predicted
   height ``p_z``, ``2 p_z |h| / (σ_h² + σ_p²)``;
3. track continuity: the height is continuous, so the detections are cut into passes
   only where the ball can have crossed the plane between two consecutive detections
   (``h₁ + h₂ <= max_speed · Δt + 2 (σ₁ + σ₂)``) or the track has a gap; every
   detection of a pass takes the side its summed log-likelihood ratio prefers, so a
   single ambiguous detection cannot flip alone.

Choosing sides by alternating a rigid fit of the chosen hypotheses with re-choosing the
nearer one gives every detection a free sign: over a thin slab of centres some wrong
pose with wrong sides fits about as well as the truth, and whole short captures came
out mirrored without a warning (docs/lidar.md, "The 2D hemisphere ambiguity"); the
side-free fit has no such freedom.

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
from ballcal.calibrate.transforms import homogeneous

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


def _plane_start(a: Array, q: Array) -> Array | None:
    """``ref_from_sensor`` (4, 4) from the scan-plane coordinates alone, which have no
    ambiguity: the first two rows of ``sensor_from_ref`` by linear least squares of
    ``(x, y)`` on the reference points, made orthonormal, the third their cross product
    (so no mirror image), its offset the one that best gives ``|z| = h``."""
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
    cost = np.sum((np.abs(z0[None, :] + grid[:, None]) - h[None, :]) ** 2, axis=1)
    tz = float(grid[int(np.argmin(cost))])
    sensor_from_ref = np.eye(4)
    sensor_from_ref[:2, :3] = rows
    sensor_from_ref[2, :3] = r3
    # the in-plane offsets that go with the orthonormal rows
    sensor_from_ref[:2, 3] = np.mean(a[:, :2] - q @ rows.T, axis=0)
    sensor_from_ref[2, 3] = tz
    return np.asarray(np.linalg.inv(sensor_from_ref), dtype=np.float64)


def _normal_search(
    a: Array, cov: Array, q: Array, *, track_sd_m: float, directions: int = 600, keep: int = 6
) -> list[Array]:
    """Start poses from a search over the scan plane's normal: for each of ``directions``
    unit normals spread over the sphere (a Fibonacci lattice), the in-plane rotation and
    offset by 2D Procrustes of the detections' ``(x, y)`` on the track projected onto the
    plane, the offset along the normal from ``|h|`` on a grid; scored by the truncated
    (3σ) squared residuals of :func:`fit_scan_pose`. Returns the ``keep`` best poses at
    least 10° apart (their normals), as ``ref_from_sensor`` (4, 4)."""
    n_pts = a.shape[0]
    t2 = track_sd_m * track_sd_m
    s_xy = np.sqrt(0.5 * (cov[:, 0, 0] + cov[:, 1, 1]) + t2)
    s_h = np.sqrt(np.maximum(cov[:, 2, 2], 0.0) + t2)
    h = np.abs(a[:, 2])
    k = np.arange(directions) + 0.5
    polar = np.arccos(1.0 - 2.0 * k / directions)
    azim = np.pi * (1.0 + 5.0**0.5) * k
    normals = np.stack(
        [np.cos(azim) * np.sin(polar), np.sin(azim) * np.sin(polar), np.cos(polar)], axis=1
    )
    c2 = a[:, :2] - a[:, :2].mean(axis=0)
    scored: list[tuple[float, Array]] = []
    for nrm in normals:
        helper = np.array([1.0, 0.0, 0.0]) if abs(nrm[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        u = np.cross(nrm, helper)
        u /= np.linalg.norm(u)
        v = np.cross(nrm, u)  # (u, v, n) right-handed
        q2 = np.stack([q @ u, q @ v], axis=1)
        q2c = q2 - q2.mean(axis=0)
        m = c2.T @ q2c  # proper 2D rotation best mapping q2 onto (x, y)
        ang = np.arctan2(m[1, 0] - m[0, 1], m[0, 0] + m[1, 1])
        r2 = np.array([[np.cos(ang), -np.sin(ang)], [np.sin(ang), np.cos(ang)]])
        t_in = a[:, :2].mean(axis=0) - r2 @ q2.mean(axis=0)
        e_xy = (a[:, :2] - (q2 @ r2.T + t_in)) / s_xy[:, None]
        z = q @ nrm
        grid = np.linspace(z.min() - 0.5, z.max() + 0.5, 121)
        e_h = (h[None, :] - np.abs(z[None, :] - grid[:, None])) / s_h[None, :]
        cost_h = np.minimum(e_h**2, 9.0).sum(axis=1)
        best = int(np.argmin(cost_h))
        cost = float(np.minimum(e_xy**2, 9.0).sum() + cost_h[best])
        sensor_from_ref = np.eye(4)
        sensor_from_ref[0, :3] = r2[0, 0] * u + r2[0, 1] * v
        sensor_from_ref[1, :3] = r2[1, 0] * u + r2[1, 1] * v
        sensor_from_ref[2, :3] = nrm
        sensor_from_ref[:2, 3] = t_in
        sensor_from_ref[2, 3] = -grid[best]
        scored.append((cost / max(n_pts, 1), sensor_from_ref))
    scored.sort(key=lambda c: c[0])
    out: list[Array] = []
    for _, sfr in scored:
        if all(float(sfr[2, :3] @ o[2, :3]) < np.cos(np.radians(10.0)) for o in out):
            out.append(sfr)
        if len(out) >= keep:
            break
    return [np.asarray(np.linalg.inv(o), dtype=np.float64) for o in out]


def fit_scan_pose(
    centres_m: Array,
    covariances_m2: Array,
    ref_points_m: Array,
    start_ref_from_sensor: Array,
    *,
    track_sd_m: float = 0.003,
    radius_m: float | None = None,
) -> tuple[Array, float, Array]:
    """The 2D LiDAR's ``ref_from_sensor`` from its detections without choosing sides.

    ``centres_m`` (N, 3): one hypothesis per detection (only ``x``, ``y`` and ``|z|``
    are used); ``covariances_m2`` (N, 3, 3) its covariance; ``ref_points_m`` (N, 3): the
    ball at each detection from the other sensors (reference frame). Robust (soft-L1,
    scale 3σ) least squares of ``((x − p_x)/σ_xy, (y − p_y)/σ_xy, (|h| − |p_z|)/σ_h)``,
    ``p = sensor_from_ref · q``, σ² the detection's variance plus ``track_sd_m²``, over a
    rotation vector and translation from ``start_ref_from_sensor``. With the ball's
    ``radius_m``: the cut circle's ``(x, y, ρ̂)`` instead, whitened by its covariance plus
    ``track_sd_m²`` (:mod:`calibrate.joint_scan`, the joint solve's model). Returns
    ``(pose (4, 4), robust cost per detection, predicted heights p_z (N,))``."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    if radius_m is not None:
        return _fit_scan_pose_circles(
            centres_m, covariances_m2, ref_points_m, start_ref_from_sensor, track_sd_m, radius_m
        )

    h = np.abs(centres_m[:, 2])
    t2 = track_sd_m * track_sd_m
    s_xy = np.sqrt(0.5 * (covariances_m2[:, 0, 0] + covariances_m2[:, 1, 1]) + t2)
    s_h = np.sqrt(np.maximum(covariances_m2[:, 2, 2], 0.0) + t2)
    r0, t0 = start_ref_from_sensor[:3, :3], start_ref_from_sensor[:3, 3]

    def pose(x: Array) -> tuple[Array, Array]:
        return Rotation.from_rotvec(x[:3]).as_matrix() @ r0, t0 + x[3:]

    def fun(x: Array) -> Array:
        rot, t = pose(x)
        p = (ref_points_m - t) @ rot  # sensor frame
        return np.concatenate(
            [
                (centres_m[:, 0] - p[:, 0]) / s_xy,
                (centres_m[:, 1] - p[:, 1]) / s_xy,
                (h - np.abs(p[:, 2])) / s_h,
            ]
        )

    sol = least_squares(fun, np.zeros(6), loss="soft_l1", f_scale=3.0, x_scale=0.1)
    rot, t = pose(np.asarray(sol.x, dtype=np.float64))
    p = (ref_points_m - t) @ rot
    return homogeneous(rot, t), float(sol.cost) / max(h.size, 1), p[:, 2]


def _fit_scan_pose_circles(
    centres_m: Array,
    covariances_m2: Array,
    ref_points_m: Array,
    start_ref_from_sensor: Array,
    track_sd_m: float,
    radius_m: float,
) -> tuple[Array, float, Array]:
    """:func:`fit_scan_pose` with the cut-circle model."""
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    from ballcal.calibrate.joint_scan import ScanRows, scan_observations, scan_predict

    obs, cov = scan_observations(centres_m, covariances_m2, radius_m)
    rows = ScanRows.of(np.ones(obs.shape[0], dtype=bool), cov)
    total = cov + track_sd_m * track_sd_m * np.eye(3)
    chol = np.linalg.cholesky(np.linalg.inv(total))  # Lᵀ L = Σ⁻¹ with L = cholᵀ
    ones = np.ones(obs.shape[0])
    r0, t0 = start_ref_from_sensor[:3, :3], start_ref_from_sensor[:3, 3]

    def pose(x: Array) -> tuple[Array, Array]:
        return Rotation.from_rotvec(x[:3]).as_matrix() @ r0, t0 + x[3:]

    def fun(x: Array) -> Array:
        rot, t = pose(x)
        p = (ref_points_m - t) @ rot
        pred = scan_predict(p, ones, radius_m, False, rows.gain, rows.sigma_m)[0]
        return np.asarray(np.einsum("nji,nj->ni", chol, obs - pred).ravel(), dtype=np.float64)

    sol = least_squares(fun, np.zeros(6), loss="soft_l1", f_scale=3.0, x_scale=0.1)
    rot, t = pose(np.asarray(sol.x, dtype=np.float64))
    p = (ref_points_m - t) @ rot
    return homogeneous(rot, t), float(sol.cost) / max(obs.shape[0], 1), p[:, 2]


def resolve_hemispheres(
    track: CentreTrack,
    ref_points_m: Array,
    ref_found: npt.NDArray[np.bool_],
    *,
    max_gap_ns: int = 150_000_000,
    min_points: int = 6,
    max_speed_m_s: float = 2.0,
    track_sd_m: float = 0.003,
    radius_m: float | None = None,
) -> tuple[CentreTrack, HemisphereReport, Array]:
    """Choose a hemisphere per detection of a 2D LiDAR track (module doc).

    ``track``: ``centres_m`` the above-the-plane hypotheses, ``alt_centres_m`` the below
    ones (sensor frame, both with covariances); ``ref_points_m`` (N, 3) / ``ref_found``
    (N,): the ball in the reference frame at the track's stamps from the other sensors
    (:func:`ball_track_at`). ``radius_m``: the ball radius the detector assumed, for the
    cut-circle model of :func:`fit_scan_pose` (None: the ``|h|`` model). Returns
    ``(the chosen track (detections without the
    reference track left out), the report, the ref_from_sensor (4, 4) of the side-free
    pose fit, :func:`fit_scan_pose`)``. Raises :class:`CalibrationError` when fewer than
    ``min_points`` detections meet the reference track. ``max_speed_m_s``: the fastest
    the ball moves across the plane (for the continuity rule); ``track_sd_m``: the 1σ
    of the other sensors' track, added to each detection's.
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
    cov_ok = cov_a[ok]
    starts = []
    plane = _plane_start(a, qv)
    if plane is not None:
        starts.append(plane)
    on_plane = a * np.array([1.0, 1.0, 0.0])  # ±h average to the plane: no side taken
    for hyp in (on_plane, a, b):  # rigid fits of the centres on the plane, and uniform choices
        try:
            starts.append(fit_pairwise(qv, hyp, label=f"{track.sensor} hemisphere").a_from_b)
        except CalibrationError:
            continue
    starts.extend(_normal_search(a, cov_ok, qv, track_sd_m=track_sd_m))
    fits = [
        fit_scan_pose(a, cov_ok, qv, st, track_sd_m=track_sd_m, radius_m=radius_m) for st in starts
    ]
    fits.sort(key=lambda f: f[1])
    pose, cost, p_z = fits[0]
    # another minimum that puts the ball on other sides and fits about as well (a
    # log-likelihood within DECIDED_LLR of the best): the data cannot tell them apart
    # (typically the ball crossed the plane along nearly one line)
    sure = np.abs(a[:, 2]) >= 0.02
    for other_pose, other_cost, other_z in fits[1:]:
        flips = int(np.sum(((other_z > 0) != (p_z > 0)) & sure))
        if flips > max(1, 0.01 * int(sure.sum())) and (
            a.shape[0] * (other_cost - cost) < DECIDED_LLR
        ):
            angle = float(
                np.degrees(
                    np.arccos(
                        np.clip((np.trace(other_pose[:3, :3].T @ pose[:3, :3]) - 1) / 2, -1, 1)
                    )
                )
            )
            raise CalibrationError(
                f"{track.sensor}: the hemisphere is ambiguous: two poses {angle:.1f} deg "
                f"apart, with {flips} of {a.shape[0]} detections on other sides, fit the "
                "other sensors' ball track equally well (the ball crossed the scan plane "
                "along nearly one line? carry it through the plane at well-spread places)"
            )
    rot, t = pose[:3, :3], pose[:3, 3]
    # log-likelihood ratio per detection of "above" (+|h|) against "below" (−|h|) given
    # the predicted height: ((p_z + |h|)² − (p_z − |h|)²) / 2σ² = 2 p_z |h| / σ²
    var = np.maximum(cov_ok[:, 2, 2], 0.0) + track_sd_m * track_sd_m
    llr = 2.0 * p_z * np.abs(a[:, 2]) / var  # > 0: above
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
