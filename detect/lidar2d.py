"""Ball detection in 2D LiDAR scans: a circle fit, and the hemisphere ambiguity.

The scan plane (the sensor's x-y plane) cuts the ball in a circle of radius
``ρ = √(r² − h²)``, ``h`` the centre's distance from the plane. Per scan:

1. **Static background**: per sample, the median range over up to
   :data:`detect.lidar.BACKGROUND_SWEEPS` scans spread over the log; foreground returns
   are nearer by more than ``4 σ + 5 cm``.
2. **Clustering** of the foreground points (links shorter than 1.5 ball radii).
3. **Circle fit**: bounded least squares of ``‖p − c‖ − ρ`` over the centre ``(x, y)``
   and ``ρ ≤ r`` (a ball cut near its equator fits at ``ρ = r``); returns more than 3 σ
   off the circle (mixed pixels at the arc's ends) are dropped one by one and the
   circle refitted.
4. **Two hypotheses**: ``(x, y, +h)`` (above the plane, ``centre_m``) and
   ``(x, y, −h)`` (below, ``alt_centre_m``), each with its 3×3 covariance (``h``'s
   variance from ``ρ``'s, ``(ρ σ_ρ)² / (h² + 2 ρ σ_ρ)``, finite at ``h = 0``).

Which hypothesis holds is left to the calibration
(:func:`calibrate.hemisphere.resolve_hemispheres`), which compares both with the ball
track the other sensors see and keeps the choice continuous along the track.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.detect.errors import DetectError
from ballcal.detect.frame import Observation
from ballcal.detect.lidar import BACKGROUND_SWEEPS, _clusters
from ballcal.schemas.gen import ballcal_pb2 as pb
from ballcal.schemas.rig import Modality, Rig, SensorSpec

F64 = npt.NDArray[np.float64]

MIN_SCAN_POINTS = 4
"""Fewest returns on the ball for a circle fit."""


@dataclass(frozen=True, eq=False)
class CircleFit:
    """A circle in the scan plane: centre ``(x, y)`` (m), radius ``rho_m``, their 3×3
    covariance (over x, y, ρ), the RMS range residual and the (N,) range residuals."""

    centre_xy_m: F64
    rho_m: float
    covariance: F64
    rms_m: float
    residuals_m: F64


def fit_circle_ranges(
    points_xy: F64, *, range_noise_m: float, max_radius_m: float | None = None
) -> CircleFit | None:
    """Circle through (N, 2) returns (N >= 3) seen from the origin, radius at most
    ``max_radius_m`` (the ball's): bounded least squares (``scipy.optimize.least_squares``)
    of the distances ``‖p − c‖ − ρ``, from three starts behind the arc's middle (ρ at
    30, 60 and 95 % of the bound), the best kept. The covariance is ``σ̂² (JᵀJ)⁻¹`` with
    ``σ̂²`` the residuals' variance but at least ``range_noise_m²``: a fit of a few
    returns (n − 3 degrees of freedom, 1 for four returns) estimates its own noise
    poorly, and a small cut circle seen by four or five rays would otherwise claim
    a precision it does not have. None when degenerate."""
    from scipy.optimize import least_squares

    n = points_xy.shape[0]
    if n < 3:
        return None
    r_max = float(max_radius_m) if max_radius_m is not None else 10.0
    mid = points_xy[np.argmin(np.linalg.norm(points_xy, axis=1))]
    ray = mid / max(float(np.linalg.norm(mid)), 1e-12)

    def fun(p: F64) -> F64:
        return np.asarray(np.linalg.norm(points_xy - p[:2], axis=1) - p[2], dtype=np.float64)

    def jac(p: F64) -> F64:
        diff = p[:2] - points_xy
        dist = np.maximum(np.linalg.norm(diff, axis=1), 1e-12)
        return np.concatenate([diff / dist[:, None], -np.ones((n, 1))], axis=1)

    best = None
    for frac in (0.3, 0.6, 0.95):
        rho0 = frac * r_max
        x0 = np.array([*(mid + ray * rho0), rho0])
        sol = least_squares(
            fun, x0, jac=jac, bounds=([-np.inf, -np.inf, 1e-4], [np.inf, np.inf, r_max])
        )
        if best is None or sol.cost < best.cost:
            best = sol
    assert best is not None
    p = np.asarray(best.x, dtype=np.float64)
    res = fun(p)
    j = jac(p)
    rms = float(np.sqrt(np.mean(res**2)))
    sigma2 = max(float(res @ res) / max(n - 3, 1), range_noise_m * range_noise_m, 1e-8)
    jtj = j.T @ j
    if np.linalg.cond(jtj) > 1e12:
        return None
    cov = sigma2 * np.linalg.inv(jtj)
    return CircleFit(
        centre_xy_m=p[:2].copy(),
        rho_m=float(p[2]),
        covariance=0.5 * (cov + cov.T),
        rms_m=rms,
        residuals_m=res,
    )


def hemisphere_hypotheses(fit: CircleFit, radius_m: float) -> tuple[F64, F64, F64, F64]:
    """``(above (3,), below (3,), cov_above (3, 3), cov_below (3, 3))``: the ball centre
    above and below the scan plane, with ``h = √(r² − ρ²)`` (0 when ``ρ >= r``)."""
    rho = min(fit.rho_m, radius_m)
    h = math.sqrt(max(radius_m * radius_m - rho * rho, 0.0))
    s_rho = math.sqrt(max(float(fit.covariance[2, 2]), 0.0))
    var_h = (rho * s_rho) ** 2 / (h * h + 2.0 * rho * s_rho + 1e-12)
    # dh/dρ = -ρ/h, damped like var_h near the plane
    g = -rho * h / (h * h + 2.0 * rho * s_rho + 1e-12)
    cov = np.zeros((3, 3))
    cov[:2, :2] = fit.covariance[:2, :2]
    cov[:2, 2] = cov[2, :2] = g * fit.covariance[:2, 2]
    cov[2, 2] = var_h
    below = cov.copy()
    below[:2, 2] = below[2, :2] = -cov[:2, 2]
    x, y = fit.centre_xy_m
    return np.array([x, y, h]), np.array([x, y, -h]), cov, below


@dataclass(frozen=True, eq=False)
class ScanDetection:
    """:func:`detect_scan`'s answer: the observation (``centre_m`` above the plane), the
    other hypothesis (below; None when rejected) and the observation's stamp."""

    observation: Observation
    alt_centre_m: F64 | None
    alt_covariance_m2: F64 | None
    stamp_ns: int


def sample_times_ns(sensor: SensorSpec) -> npt.NDArray[np.int64]:
    """(N,) time of each scan sample after the scan's stamp (a mirror turning once per
    period: ``i · step / 360° / rate``)."""
    if sensor.lidar is None:
        raise DetectError(f"sensor {sensor.name}: not a LiDAR")
    i = np.arange(sensor.lidar.columns, dtype=np.float64)
    t = i * sensor.lidar.azimuth_step_deg / 360.0 / sensor.frame_rate_hz
    return np.round(t * 1e9).astype(np.int64)


def detect_scan(
    sensor: SensorSpec,
    angles_rad: F64,
    ranges_m: F64,
    stamp_ns: int,
    background_m: F64,
    radius_m: float,
) -> ScanDetection:
    """Detect the ball in one 2D scan (module doc); ``background_m``: (N,) per-sample
    background range (NaN where none)."""
    t0 = time.perf_counter()
    if sensor.lidar is None or sensor.modality is not Modality.LIDAR2D:
        raise DetectError(f"sensor {sensor.name}: detect_scan needs a lidar2d sensor")
    sigma = max(sensor.lidar.range_noise_m, 1e-3)
    n = ranges_m.size

    def reject(reason: int, detail: str) -> ScanDetection:
        obs = Observation(
            sensor.name,
            False,
            reason,
            f"sensor {sensor.name}: {detail}",
            detector=pb.DETECTOR_LIDAR2D,
            elapsed_s=time.perf_counter() - t0,
        )
        return ScanDetection(obs, None, None, stamp_ns)

    if background_m.size != n or angles_rad.size != n:
        return reject(
            pb.REJECT_DECODE_ERROR,
            f"{n} ranges; the rig's scan pattern has {background_m.size} samples",
        )
    ok = np.isfinite(ranges_m) & (ranges_m > 0)
    margin = 4.0 * sigma + 0.05
    fg = ok & ~(np.isfinite(background_m) & (ranges_m >= background_m - margin))
    idx = np.flatnonzero(fg)
    if idx.size == 0:
        return reject(pb.REJECT_NOT_FOUND, "no return in front of the static background")
    pts = np.stack(
        [ranges_m[idx] * np.cos(angles_rad[idx]), ranges_m[idx] * np.sin(angles_rad[idx])], axis=1
    )
    best: tuple[tuple[int, float], CircleFit, npt.NDArray[np.intp]] | None = None
    reasons: list[tuple[int, str]] = []
    for group in _clusters(np.c_[pts, np.zeros(len(pts))], 1.5 * radius_m):
        if group.size < MIN_SCAN_POINTS:
            reasons.append((pb.REJECT_LOW_CONFIDENCE, f"{group.size} returns in the cluster"))
            continue
        fit = fit_circle_ranges(pts[group], range_noise_m=sigma, max_radius_m=radius_m)
        # mixed returns at the arc's ends: drop the worst beyond 3 σ and refit
        while (
            fit is not None
            and group.size > MIN_SCAN_POINTS
            and float(np.abs(fit.residuals_m).max()) > 3.0 * sigma
        ):
            group = np.delete(group, int(np.argmax(np.abs(fit.residuals_m))))
            fit = fit_circle_ranges(pts[group], range_noise_m=sigma, max_radius_m=radius_m)
        if fit is None:
            reasons.append((pb.REJECT_POOR_FIT, "no circle fits"))
            continue
        if fit.rho_m > radius_m + max(3.0 * math.sqrt(max(fit.covariance[2, 2], 0.0)), 0.02):
            reasons.append(
                (
                    pb.REJECT_RADIUS_INCONSISTENT,
                    f"a circle of radius {fit.rho_m:.3f} m, wider than the ball",
                )
            )
            continue
        if fit.rms_m > 2.5 * sigma:
            reasons.append((pb.REJECT_POOR_FIT, f"circle fit RMS {1e3 * fit.rms_m:.1f} mm"))
            continue
        key = (int(group.size), -fit.rms_m)
        if best is None or key > best[0]:
            best = (key, fit, group)
    if best is None:
        reason, detail = reasons[0] if reasons else (pb.REJECT_NOT_FOUND, "no cluster")
        return reject(reason, detail)
    _, fit, group = best
    above, below, cov_a, cov_b = hemisphere_hypotheses(fit, radius_m)
    t_mean = round(float(sample_times_ns(sensor)[idx[group]].mean()))
    obs = Observation(
        sensor.name,
        True,
        pb.REJECT_NONE,
        "",
        detector=pb.DETECTOR_LIDAR2D,
        confidence=float(min(1.0, group.size / 12.0)),
        centre_m=above,
        covariance_m2=cov_a,
        fit_residual=fit.rms_m,
        elapsed_s=time.perf_counter() - t0,
    )
    return ScanDetection(obs, below, cov_b, stamp_ns + t_mean)


def detect_lidar2d_scans(
    reader: Any, rig: Rig, sensors: Sequence[SensorSpec]
) -> Iterator[tuple[SensorSpec, int, int, ScanDetection]]:
    """Detect the ball in every scan of the given ``lidar2d`` sensors of an open log (two
    passes: background, then detection). Yields ``(sensor, scan index, scan stamp ns,
    detection)``."""
    from ballcal.schemas.messages import decode_laser_scan

    by_topic = {s.topics.image: s for s in sensors}
    if not by_topic:
        return
    info = reader.topics()
    pick: dict[str, set[int]] = {}
    for t, s in by_topic.items():
        n = info[t].message_count if t in info else 0
        k = min(n, BACKGROUND_SWEEPS)
        pick[s.name] = set(np.unique(np.linspace(0, n - 1, k).round().astype(int)).tolist())
    samples: dict[str, list[F64]] = {s.name: [] for s in sensors}
    seen = dict.fromkeys(samples, 0)
    for m in reader.messages(topics=list(by_topic)):
        s = by_topic[m.topic]
        i = seen[s.name]
        seen[s.name] += 1
        if i in pick[s.name]:
            _, r = decode_laser_scan(m.message)
            if s.lidar is not None and r.size == s.lidar.columns:
                samples[s.name].append(r)
    import warnings

    bgs: dict[str, F64] = {}
    for s in sensors:
        assert s.lidar is not None
        if samples[s.name]:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN samples
                bgs[s.name] = np.nanmedian(np.stack(samples[s.name]), axis=0)
        else:
            bgs[s.name] = np.full(s.lidar.columns, np.nan)
    seen = dict.fromkeys(samples, 0)
    for m in reader.messages(topics=list(by_topic)):
        s = by_topic[m.topic]
        i = seen[s.name]
        seen[s.name] += 1
        angles, ranges = decode_laser_scan(m.message)
        det = detect_scan(s, angles, ranges, m.log_time_ns, bgs[s.name], rig.ball.radius_m)
        yield s, i, m.log_time_ns, det
