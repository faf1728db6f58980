"""Ball detection in 3D LiDAR sweeps: a known-radius sphere fit on the ball's returns.

Per sensor, over the whole sequence of sweeps:

1. **Static background** (:class:`LidarBackground`): every ray (beam, column — the column
   from the return's time in the sweep, or its azimuth without times) gets the median of
   its ranges over up to :data:`BACKGROUND_SWEEPS` sweeps spread evenly over the log; a
   moving ball covers a ray in few of them.
2. **Foreground**: returns nearer than the background by more than
   ``4 σ + 5 cm`` (σ = the rig's ``range_noise_m``), or on rays with no background
   (squared ranges against per-ray thresholds cached in the background); on a log,
   :func:`foreground_cloud` runs this pass on the sweep's raw point words and decodes
   only the points kept.
3. **Clustering**: connected components of the foreground points (0.5-radius voxels,
   linked within 1.5 ball radii, ``scipy.spatial.cKDTree``); a cluster wider than the
   ball with no ball in it is rejected (``radius_inconsistent``), smaller ones than
   :attr:`LidarDetectConfig.min_points` too (``low_confidence``).
4. **RANSAC** sphere fit with the known radius, radius-bounded sampling as in Tóth,
   Pusztai & Hajder (ICRA 2020): three points whose pairwise distances are below the
   ball's diameter and whose circumradius is below its radius give the two spheres of
   radius ``r`` through them; the one farther from the sensor is kept (a LiDAR sees
   the near cap). A seeded generator and a fixed number of samples make it deterministic.
5. **Least squares** (Gauss-Newton on ``‖p − c‖ − r``) on the inliers; the centre's
   3×3 covariance is ``σ² (JᵀJ)⁻¹`` with σ the larger of the residual RMS and the
   range noise times the inlier count's small-sample factor.
6. **Sweep-time de-skew**: each return has its time in the sweep (``t_ns``); the
   observation is stamped at the inliers' mean time, and, given the ball's velocity
   from the previous detections (:class:`LidarTrack`), every inlier is moved to where
   the ball's surface was at that time before a final refit.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.detect.errors import DetectError
from ballcal.detect.frame import Observation
from ballcal.schemas.gen import ballcal_pb2 as pb
from ballcal.schemas.messages import PointCloudData
from ballcal.schemas.rig import LidarSpec, Modality, Rig, SensorSpec

F64 = npt.NDArray[np.float64]

BACKGROUND_SWEEPS = 64
"""Most sweeps the per-ray background median is taken over."""

MIN_CHORD_DEPTH = 0.3
"""Rays this close (× radius) to the ball's silhouette are left out of the range fit."""


@dataclass(frozen=True)
class LidarDetectConfig:
    """Tunables of the LiDAR detector (defaults suit the simulator and common sensors).

    ``min_points``: fewest inliers for a detection; ``ransac_samples``: RANSAC draws per
    cluster; ``inlier_sigmas``: inlier band half-width in range-noise σ (at least
    ``min_inlier_band_m``); ``max_rms_sigmas``: largest accepted fit RMS in σ;
    ``foreground_sigmas`` / ``foreground_margin_m``: how far in front of the background
    a return must be; ``deskew``: move returns to a common time using the ball track;
    ``max_centre_sd_m``: largest accepted 1σ of the centre along its worst direction.
    """

    min_points: int = 6
    ransac_samples: int = 96
    inlier_sigmas: float = 3.0
    min_inlier_band_m: float = 0.01
    max_rms_sigmas: float = 2.5
    foreground_sigmas: float = 4.0
    foreground_margin_m: float = 0.05
    deskew: bool = True
    max_centre_sd_m: float = 0.05

    def __post_init__(self) -> None:
        if self.min_points < 4:
            raise DetectError(f"lidar min_points {self.min_points}: expected at least 4")
        if self.ransac_samples < 1:
            raise DetectError(f"lidar ransac_samples {self.ransac_samples}: expected >= 1")


@dataclass(frozen=True, eq=False)
class LidarSphereFit:
    """A known-radius sphere fit. ``centre_m``: (3,); ``covariance_m2``: (3, 3);
    ``inliers``: (N,) bool over the points given; ``rms_m``: RMS of ``‖p − c‖ − r``."""

    centre_m: F64
    covariance_m2: F64
    inliers: npt.NDArray[np.bool_]
    rms_m: float


def lidar_spec(sensor: SensorSpec) -> LidarSpec:
    """The sensor's :class:`LidarSpec`; a ``DetectError`` for a camera."""
    if sensor.lidar is None:
        raise DetectError(f"sensor {sensor.name}: a {sensor.modality.value} is not a LiDAR")
    return sensor.lidar


# --------------------------------------------------------------------------- sphere fits


def spheres_from_triples(p: F64, radius_m: float) -> tuple[F64, F64, npt.NDArray[np.bool_]]:
    """The two centres of the spheres of radius ``radius_m`` through each triple of
    points ``p`` (S, 3, 3) — mirror images across the triple's plane.

    Returns ``(centres_a (S, 3), centres_b (S, 3), valid (S,))``; a triple is invalid
    when (nearly) collinear or when its circumcircle is wider than the sphere."""
    a, b, c = p[:, 0], p[:, 1], p[:, 2]
    ab, ac = b - a, c - a
    n = np.cross(ab, ac)
    n2 = np.einsum("si,si->s", n, n)
    ok = n2 > 1e-18
    n2s = np.where(ok, n2, 1.0)
    # circumcentre of each triangle
    cc = a + (
        np.cross(n, ab) * np.einsum("si,si->s", ac, ac)[:, None]
        + np.cross(ac, n) * np.einsum("si,si->s", ab, ab)[:, None]
    ) / (2.0 * n2s[:, None])
    rho2 = np.einsum("si,si->s", cc - a, cc - a)
    h2 = radius_m * radius_m - rho2
    ok &= h2 >= 0
    off = n / np.sqrt(n2s)[:, None] * np.sqrt(np.maximum(h2, 0.0))[:, None]
    return cc + off, cc - off, ok


def sphere_from_three(p: F64, radius_m: float) -> tuple[F64, F64] | None:
    """The two centres of the spheres of radius ``radius_m`` through the three points
    ``p`` (3, 3), or None (see :func:`spheres_from_triples`)."""
    ca, cb, ok = spheres_from_triples(np.asarray(p, dtype=np.float64)[None], radius_m)
    return (ca[0], cb[0]) if bool(ok[0]) else None


def refine_sphere(
    points: F64, radius_m: float, centre0: F64, *, iterations: int = 10
) -> tuple[F64, F64, F64]:
    """Gauss-Newton least squares of ``‖p − c‖ − r`` over the centre ``c``.

    Returns ``(centre (3,), residuals (N,), JᵀJ (3, 3))`` at the solution."""
    c = np.asarray(centre0, dtype=np.float64).copy()
    for _ in range(iterations):
        d = c - points
        dist = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
        res = dist - radius_m
        jac = d / dist[:, None]
        try:
            step = np.linalg.solve(jac.T @ jac + 1e-12 * np.eye(3), -jac.T @ res)
        except np.linalg.LinAlgError:
            break
        c = c + step
        if float(step @ step) < 1e-16:
            break
    d = c - points
    dist = np.maximum(np.linalg.norm(d, axis=1), 1e-12)
    res = dist - radius_m
    jac = d / dist[:, None]
    return c, res, jac.T @ jac


def refine_sphere_ranges(
    points: F64,
    radius_m: float,
    centre0: F64,
    *,
    sensor_origin: F64 | None = None,
    iterations: int = 10,
    min_depth: float = MIN_CHORD_DEPTH,
) -> tuple[F64, F64, F64, npt.NDArray[np.bool_]]:
    """Gauss-Newton least squares of the *range* residuals: each point is a return
    along the ray from ``sensor_origin`` (default the frame's origin) through it, and
    the predicted range is the ray's first intersection with the sphere,
    ``ρ̂ = a − √(r² − |c|² + a²)`` with ``a = d·c`` (c relative to the origin). This is
    the maximum-likelihood fit for range noise: unlike ``‖p − c‖ − r`` it has no bias
    towards the sensor (a return displaced along an oblique ray also moves sideways,
    which lengthens ``‖p − c‖`` on average). Rays that pass the sphere's surface at less
    than ``min_depth · r`` from its silhouette (``√(r² − miss²) < min_depth · r``) are
    left out (their predicted range is unstable).

    Returns ``(centre (3,), range residuals (N,) (NaN where left out), JᵀJ (3, 3),
    used (N,))``."""
    origin = np.zeros(3) if sensor_origin is None else np.asarray(sensor_origin)
    rel = points - origin
    rho = np.linalg.norm(rel, axis=1)
    d = rel / np.maximum(rho, 1e-12)[:, None]
    c = np.asarray(centre0, dtype=np.float64) - origin
    q_min = (min_depth * radius_m) ** 2

    def model(c: F64) -> tuple[F64, F64, npt.NDArray[np.bool_]]:
        a = d @ c
        q = radius_m * radius_m - float(c @ c) + a * a
        ok = q >= q_min
        sq = np.sqrt(np.maximum(q, q_min))
        res = rho - (a - sq)
        jac = -(d + (c[None, :] - a[:, None] * d) / sq[:, None])  # ∂res/∂c
        return res, jac, ok

    for _ in range(iterations):
        res, jac, ok = model(c)
        if int(ok.sum()) < 3:
            break
        j, r = jac[ok], res[ok]
        try:
            step = np.linalg.solve(j.T @ j + 1e-12 * np.eye(3), -j.T @ r)
        except np.linalg.LinAlgError:
            break
        c = c + step
        if float(step @ step) < 1e-16:
            break
    res, jac, ok = model(c)
    j = jac[ok]
    return c + origin, np.where(ok, res, np.nan), j.T @ j, ok


def ransac_sphere(
    points: F64,
    radius_m: float,
    rng: np.random.Generator,
    *,
    band_m: float,
    samples: int = 96,
    sensor_origin: F64 | None = None,
) -> tuple[F64, npt.NDArray[np.bool_]] | None:
    """RANSAC centre of a known-radius sphere through (N, 3) ``points`` (N >= 3).

    Radius-bounded sampling: of ``4 · samples`` random triples, those whose pairwise
    distances are within the ball's diameter and whose circumradius is within its
    radius are kept (at most ``samples``); of each triple's two spheres the one farther
    from ``sensor_origin`` (default the frame's origin) is scored. Returns ``(centre
    (3,), inliers (N,))`` of the sphere with the most points within ``band_m`` of its
    surface (ties: the lower summed truncated residual), or None when no triple gives
    a sphere."""
    n = points.shape[0]
    if n < 3:
        return None
    origin = np.zeros(3) if sensor_origin is None else np.asarray(sensor_origin)
    diam2 = (2.0 * radius_m) ** 2
    idx = rng.integers(0, n, size=(4 * samples, 3))
    tri = points[idx]  # (S, 3, 3)
    distinct = (idx[:, 0] != idx[:, 1]) & (idx[:, 0] != idx[:, 2]) & (idx[:, 1] != idx[:, 2])
    d01 = np.sum((tri[:, 0] - tri[:, 1]) ** 2, axis=1)
    d02 = np.sum((tri[:, 0] - tri[:, 2]) ** 2, axis=1)
    d12 = np.sum((tri[:, 1] - tri[:, 2]) ** 2, axis=1)
    keep = distinct & (d01 <= diam2) & (d02 <= diam2) & (d12 <= diam2)
    tri = tri[keep]
    if tri.shape[0] == 0:
        return None
    ca, cb, ok = spheres_from_triples(tri, radius_m)
    far_a = np.linalg.norm(ca - origin, axis=1) >= np.linalg.norm(cb - origin, axis=1)
    cand = np.where(far_a[:, None], ca, cb)[ok][:samples]
    if cand.shape[0] == 0:
        return None
    r = np.abs(np.linalg.norm(points[None, :, :] - cand[:, None, :], axis=2) - radius_m)
    count = (r < band_m).sum(axis=1)
    cost = np.minimum(r, band_m).sum(axis=1)
    best = int(np.lexsort((cost, -count))[0])
    c = cand[best]
    return c, r[best] < band_m


def fit_lidar_sphere(
    points: F64,
    radius_m: float,
    rng: np.random.Generator,
    *,
    range_noise_m: float,
    config: LidarDetectConfig | None = None,
    sensor_origin: F64 | None = None,
) -> LidarSphereFit | None:
    """RANSAC (:func:`ransac_sphere`) then least squares on the inliers (two rounds, the
    inlier set re-taken at the refined centre). None when RANSAC finds nothing."""
    cfg = config or LidarDetectConfig()
    band = max(cfg.inlier_sigmas * range_noise_m, cfg.min_inlier_band_m)
    found = ransac_sphere(
        points,
        radius_m,
        rng,
        band_m=band,
        samples=cfg.ransac_samples,
        sensor_origin=sensor_origin,
    )
    if found is None:
        return None
    c, inl = found
    jtj = np.eye(3)
    res = np.zeros(0)
    for _ in range(2):
        if int(inl.sum()) < 3:
            return None
        c, res, jtj = refine_sphere(points[inl], radius_m, c)
        inl = np.abs(np.linalg.norm(points - c, axis=1) - radius_m) < band
    if int(inl.sum()) < 3:
        return None
    # final fit on the range residuals (unbiased for range noise, see refine_sphere_ranges)
    c_r, res_r, jtj_r, used = refine_sphere_ranges(
        points[inl], radius_m, c, sensor_origin=sensor_origin
    )
    if int(used.sum()) >= 4:
        c, jtj = c_r, jtj_r
        res = res_r[used]  # the inliers stay those on the surface, grazing ones too
    else:
        c, res, jtj = refine_sphere(points[inl], radius_m, c)
    rms = float(np.sqrt(np.mean(res**2)))
    dof = max(res.size - 3, 1)
    sigma2 = max(float(res @ res) / dof, (0.5 * range_noise_m) ** 2, 1e-8)
    try:
        cov = sigma2 * np.linalg.inv(jtj)
    except np.linalg.LinAlgError:
        return None
    cov = 0.5 * (cov + cov.T)
    return LidarSphereFit(centre_m=c, covariance_m2=cov, inliers=inl, rms_m=rms)


# --------------------------------------------------------------------------- scan grid


def ray_indices(
    spec: LidarSpec,
    xyz: F64,
    ring: npt.NDArray[np.int64],
    t_ns: npt.NDArray[np.int64] | None = None,
    rate_hz: float | None = None,
) -> npt.NDArray[np.int64]:
    """(N,) flat ray index ``beam · C + column`` of each point: the column from the point's
    time in the sweep (``t_ns · C · rate``) when the cloud has times and the rate is
    given, else from its azimuth."""
    if t_ns is not None and rate_hz is not None and t_ns.size and int(t_ns.max()) > 0:
        col = np.rint(t_ns * (spec.columns * rate_hz * 1e-9)).astype(np.int64)
    else:
        xy = xyz[:, :2].astype(np.float32)  # float32 azimuths: ample for a column index
        az = np.rad2deg(np.arctan2(xy[:, 1], xy[:, 0]), dtype=np.float32)
        step = np.float32(spec.azimuth_step_deg)
        col = np.round((az - np.float32(spec.azimuth_start_deg)) / step).astype(np.int64)
    col %= spec.columns
    beam = np.clip(ring, 0, spec.beams - 1)
    return np.asarray(beam * spec.columns + col, dtype=np.int64)


class LidarBackground:
    """Per-ray static background range of one 3D LiDAR (median over sampled sweeps)."""

    def __init__(self, sensor: SensorSpec) -> None:
        self.spec = lidar_spec(sensor)
        self.rate_hz = sensor.frame_rate_hz
        self._samples: list[F64] = []
        self._ranges: F64 | None = None
        self._thresholds: dict[float, F64] = {}

    def add(self, cloud: PointCloudData) -> None:
        """Add one sweep to the median."""
        rays = np.full(self.spec.beams * self.spec.columns, np.nan)
        idx = ray_indices(self.spec, cloud.xyz_m, cloud.ring, cloud.t_ns, self.rate_hz)
        rays[idx] = np.linalg.norm(cloud.xyz_m, axis=1)
        self._samples.append(rays)
        self._ranges = None
        self._thresholds = {}

    @property
    def ranges_m(self) -> F64:
        """(B · C,) background range per ray, NaN where no sweep had a return."""
        if self._ranges is None:
            if not self._samples:
                self._ranges = np.full(self.spec.beams * self.spec.columns, np.nan)
            else:
                import warnings

                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN rays
                    self._ranges = np.nanmedian(np.stack(self._samples), axis=0)
        return self._ranges

    def foreground_below_m2(self, margin_m: float) -> F64:
        """(B · C,) per ray, the squared range below which a return is foreground: ``(bg −
        margin)²``; ``inf`` on rays without background, 0 where ``bg <= margin``."""
        hit = self._thresholds.get(margin_m)
        if hit is None:
            bg = self.ranges_m
            thr = bg - margin_m
            with np.errstate(invalid="ignore"):
                hit = np.where(np.isnan(bg), np.inf, np.where(thr > 0, thr * thr, 0.0))
            self._thresholds[margin_m] = hit
        return hit

    def __len__(self) -> int:
        return len(self._samples)


def foreground_mask(
    spec: LidarSpec,
    background: LidarBackground,
    xyz: F64,
    ring: npt.NDArray[np.int64],
    t_ns: npt.NDArray[np.int64],
    margin_m: float,
) -> npt.NDArray[np.bool_]:
    """(N,) the returns nearer than the background by more than ``margin_m`` (module doc,
    step 2), or on rays without background; never a return at range 0 or not finite."""
    r2 = np.einsum("ij,ij->i", xyz, xyz)
    below = background.foreground_below_m2(margin_m)
    idx = ray_indices(spec, xyz, ring, t_ns, background.rate_hz)
    return np.asarray((r2 > 0) & (r2 < below[idx]), dtype=bool)


def foreground_cloud(
    msg: Any,
    sensor: SensorSpec,
    background: LidarBackground,
    config: LidarDetectConfig | None = None,
) -> PointCloudData:
    """The returns of a ``foxglove.PointCloud`` sweep that can be foreground (step 2),
    decoded: what :func:`detect_sweep` needs of a sweep. In ballcal's own point layout
    with point times (:func:`schemas.messages.own_layout_words`) the whole-sweep pass
    runs on the raw 32-bit words (float32 squared ranges, ray indices from the ``t_ns`` words, one
    gather of the background's thresholds, widened by 1e-5 so the set is never smaller
    than the float64 test's) and only the points kept are converted; other layouts are
    decoded in full. A ``SchemaError`` when the cloud is malformed."""
    from ballcal.schemas.messages import decode_point_cloud, own_layout_words, stamp_ns_of

    spec = lidar_spec(sensor)
    cfg = config or LidarDetectConfig()
    margin = cfg.foreground_sigmas * max(spec.range_noise_m, 1e-3) + cfg.foreground_margin_m
    words = own_layout_words(msg)
    if words is None or not (words.shape[0] and int(words[:, 5].max()) > 0):
        cloud = decode_point_cloud(msg)
        fg = foreground_mask(spec, background, cloud.xyz_m, cloud.ring, cloud.t_ns, margin)
        return dataclasses.replace(
            cloud,
            xyz_m=cloud.xyz_m[fg],
            intensity=cloud.intensity[fg],
            ring=cloud.ring[fg],
            t_ns=cloud.t_ns[fg],
        )
    f = words[:, :3].view("<f4")
    x, y, z = f[:, 0], f[:, 1], f[:, 2]
    r2 = x * x + y * y + z * z
    # the column from the point's time, as ray_indices computes it
    col = np.rint(words[:, 5] * (spec.columns * background.rate_hz * 1e-9)).astype(np.int64)
    col %= spec.columns
    ring = np.minimum(words[:, 4] & 0xFFFF, spec.beams - 1).astype(np.int64)
    below = background.foreground_below_m2(margin)[ring * spec.columns + col]
    keep = np.flatnonzero((r2 > 0) & (r2 < below * (1 + 1e-5)))
    kw = words[keep]
    return PointCloudData(
        xyz_m=kw[:, :3].view("<f4").astype(np.float64),
        intensity=kw[:, 3].view("<f4").astype(np.float64),
        ring=(kw[:, 4] & 0xFFFF).astype(np.int64),
        t_ns=kw[:, 5].astype(np.int64),
        stamp_ns=stamp_ns_of(msg.timestamp),
        frame_id=msg.frame_id,
    )


@dataclass
class LidarTrack:
    """The ball's last detections in one sensor (for the de-skew velocity)."""

    stamps_ns: list[int] = field(default_factory=list)
    centres_m: list[F64] = field(default_factory=list)
    max_gap_ns: int = 300_000_000

    def velocity(self, stamp_ns: int) -> F64 | None:
        """Ball velocity (m/s, sensor frame) from the last two detections, if recent."""
        if len(self.stamps_ns) < 2 or stamp_ns - self.stamps_ns[-1] > self.max_gap_ns:
            return None
        dt = (self.stamps_ns[-1] - self.stamps_ns[-2]) * 1e-9
        if not 0 < dt <= self.max_gap_ns * 1e-9:
            return None
        return np.asarray((self.centres_m[-1] - self.centres_m[-2]) / dt, dtype=np.float64)

    def update(self, stamp_ns: int, centre_m: F64 | None) -> None:
        if centre_m is None:
            return
        self.stamps_ns = [*self.stamps_ns[-1:], stamp_ns]
        self.centres_m = [*self.centres_m[-1:], np.asarray(centre_m, dtype=np.float64)]


def _clusters(points: F64, link_m: float) -> list[npt.NDArray[np.intp]]:
    """Connected components of the points: points in one voxel of ``link_m / 3`` belong
    together, and voxels whose centroids are within ``link_m`` are linked."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    if points.shape[0] == 0:
        return []
    keys = np.floor(points / (link_m / 3.0)).astype(np.int64)
    _, vox, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    vox = vox.ravel()
    cent = np.zeros((counts.size, 3))
    np.add.at(cent, vox, points)
    cent /= counts[:, None]
    pairs = cKDTree(cent).query_pairs(link_m, output_type="ndarray")
    m = counts.size
    graph = coo_matrix((np.ones(pairs.shape[0]), (pairs[:, 0], pairs[:, 1])), shape=(m, m))
    n, vlabels = connected_components(graph, directed=False)
    labels = vlabels[vox]
    order = np.argsort(labels, kind="stable")
    splits = np.flatnonzero(np.diff(labels[order])) + 1
    return [np.asarray(g, dtype=np.intp) for g in np.split(order, splits)][:n]


@dataclass(frozen=True, eq=False)
class SweepDetection:
    """:func:`detect_sweep`'s answer: the observation, its stamp and the ball's points."""

    observation: Observation
    stamp_ns: int
    points_m: F64
    inliers: npt.NDArray[np.bool_]


def detect_sweep(
    sensor: SensorSpec,
    cloud: PointCloudData,
    background: LidarBackground,
    radius_m: float,
    *,
    track: LidarTrack | None = None,
    config: LidarDetectConfig | None = None,
    seed: int = 0,
) -> SweepDetection:
    """Detect the ball in one 3D sweep (module doc, steps 2-6).

    ``cloud``: the sweep (sensor frame); ``background``: the sensor's static background;
    ``track``: updated in place with the detection (de-skew velocity). The observation's
    stamp is the sweep's stamp plus the inliers' mean point time (the sweep's stamp
    when nothing is found).
    """
    t0 = time.perf_counter()
    cfg = config or LidarDetectConfig()
    if sensor.lidar is None or sensor.modality is not Modality.LIDAR3D:
        raise DetectError(f"sensor {sensor.name}: detect_sweep needs a lidar3d sensor")
    spec = sensor.lidar
    sigma = max(spec.range_noise_m, 1e-3)
    xyz, t_ns = cloud.xyz_m, cloud.t_ns
    margin = cfg.foreground_sigmas * sigma + cfg.foreground_margin_m
    fg = foreground_mask(spec, background, xyz, cloud.ring, t_ns, margin)
    pts, pts_t, pts_ring = xyz[fg], t_ns[fg], cloud.ring[fg]
    empty = np.zeros((0, 3))

    def reject(reason: int, detail: str) -> SweepDetection:
        obs = Observation(
            sensor.name,
            False,
            reason,
            f"sensor {sensor.name}: {detail}",
            detector=pb.DETECTOR_LIDAR,
            elapsed_s=time.perf_counter() - t0,
        )
        return SweepDetection(obs, cloud.stamp_ns, empty, np.zeros(0, dtype=bool))

    if pts.shape[0] == 0:
        return reject(pb.REJECT_NOT_FOUND, "no return in front of the static background")
    rng = np.random.default_rng([seed, 17])
    best: tuple[tuple[int, float], LidarSphereFit, npt.NDArray[np.intp]] | None = None
    reasons: list[tuple[int, str]] = []
    extent_limit = 2.0 * radius_m + 6.0 * sigma + 0.05
    for group in _clusters(pts, 1.5 * radius_m):
        if group.size < cfg.min_points:
            reasons.append((pb.REJECT_LOW_CONFIDENCE, f"{group.size} returns in the cluster"))
            continue
        g = pts[group]
        extent = float(np.linalg.norm(g.max(axis=0) - g.min(axis=0)))
        fit = fit_lidar_sphere(g, radius_m, rng, range_noise_m=sigma, config=cfg)
        if fit is None or int(fit.inliers.sum()) < cfg.min_points:
            if extent > extent_limit:
                reasons.append(
                    (
                        pb.REJECT_RADIUS_INCONSISTENT,
                        f"a cluster {extent:.2f} m across with no ball of radius "
                        f"{radius_m:g} m in it",
                    )
                )
            else:
                reasons.append((pb.REJECT_POOR_FIT, f"no sphere of radius {radius_m:g} m fits"))
            continue
        rings = np.unique(pts_ring[group][fit.inliers])
        if spec.beams > 1 and rings.size < 2:
            reasons.append(
                (pb.REJECT_POOR_FIT, f"the ball's returns lie on one beam (ring {rings[0]})")
            )
            continue
        worst_sd = math.sqrt(max(float(np.linalg.eigvalsh(fit.covariance_m2)[-1]), 0.0))
        if worst_sd > cfg.max_centre_sd_m:
            reasons.append(
                (
                    pb.REJECT_POOR_FIT,
                    f"the centre is poorly determined (1σ {1e3 * worst_sd:.0f} mm)",
                )
            )
            continue
        if fit.rms_m > cfg.max_rms_sigmas * sigma:
            reasons.append(
                (
                    pb.REJECT_POOR_FIT,
                    f"sphere fit RMS {1e3 * fit.rms_m:.1f} mm (noise σ {1e3 * sigma:.1f} mm)",
                )
            )
            continue
        key = (int(fit.inliers.sum()), -fit.rms_m)
        if best is None or key > best[0]:
            best = (key, fit, group)
    if best is None:
        reason, detail = reasons[0] if reasons else (pb.REJECT_NOT_FOUND, "no cluster")
        return reject(reason, detail)
    _, fit, group = best
    g = pts[group]
    g_t = pts_t[group]
    inl = fit.inliers
    t_mean = round(float(g_t[inl].mean()))
    stamp = cloud.stamp_ns + t_mean
    centre, cov, rms = fit.centre_m, fit.covariance_m2, fit.rms_m
    if cfg.deskew and track is not None:
        v = track.velocity(stamp)
        if v is not None:
            dt = (t_mean - g_t) * 1e-9
            moved = g + dt[:, None] * v[None, :]
            refit = fit_lidar_sphere(moved, radius_m, rng, range_noise_m=sigma, config=cfg)
            if refit is not None and int(refit.inliers.sum()) >= cfg.min_points:
                g, fit = moved, refit
                inl, centre, cov, rms = fit.inliers, fit.centre_m, fit.covariance_m2, fit.rms_m
    if track is not None:
        track.update(stamp, centre)
    n_in = int(inl.sum())
    obs = Observation(
        sensor.name,
        True,
        pb.REJECT_NONE,
        "",
        detector=pb.DETECTOR_LIDAR,
        confidence=float(min(1.0, n_in / (4.0 * cfg.min_points))),
        centre_m=centre,
        covariance_m2=cov,
        fit_residual=rms,
        elapsed_s=time.perf_counter() - t0,
    )
    return SweepDetection(obs, stamp, g, inl)


# --------------------------------------------------------------------------- whole logs


def detect_lidar_sweeps(
    reader: Any,
    rig: Rig,
    sensors: Sequence[SensorSpec],
    *,
    config: LidarDetectConfig | None = None,
) -> Iterator[tuple[SensorSpec, int, int, int, Observation]]:
    """Detect the ball in every sweep of the given ``lidar3d`` sensors of an open log.

    Two passes over the sensors' topics: the background (:class:`LidarBackground`, from at
    most :data:`BACKGROUND_SWEEPS` sweeps evenly spread over each sensor's stream), then
    detection in stream order. Yields ``(sensor, sweep index, sweep stamp ns,
    observation stamp ns, observation)``; a sweep that cannot be decoded gives a
    ``decode_error`` observation."""
    from ballcal.schemas.errors import SchemaError
    from ballcal.schemas.messages import decode_point_cloud

    by_topic = {s.topics.image: s for s in sensors}
    if not by_topic:
        return
    info = reader.topics()
    counts = {t: (info[t].message_count if t in info else 0) for t in by_topic}
    backgrounds = {s.name: LidarBackground(s) for s in sensors}
    pick: dict[str, set[int]] = {}
    for t, s in by_topic.items():
        n = counts[t]
        k = min(n, BACKGROUND_SWEEPS)
        pick[s.name] = set(np.unique(np.linspace(0, n - 1, k).round().astype(int)).tolist())
    seen = dict.fromkeys(backgrounds, 0)
    for m in reader.messages(topics=list(by_topic)):
        s = by_topic[m.topic]
        i = seen[s.name]
        seen[s.name] += 1
        if i in pick[s.name]:
            try:
                backgrounds[s.name].add(decode_point_cloud(m.message))
            except SchemaError:
                continue
    tracks = {s.name: LidarTrack() for s in sensors}
    seen = dict.fromkeys(backgrounds, 0)
    for m in reader.messages(topics=list(by_topic)):
        s = by_topic[m.topic]
        i = seen[s.name]
        seen[s.name] += 1
        t0 = time.perf_counter()
        try:  # only the returns in front of the background are decoded
            cloud = foreground_cloud(m.message, s, backgrounds[s.name], config)
        except SchemaError as exc:
            obs = Observation(
                s.name,
                False,
                pb.REJECT_DECODE_ERROR,
                f"sensor {s.name} sweep {i}: {exc}",
                detector=pb.DETECTOR_LIDAR,
                elapsed_s=time.perf_counter() - t0,
            )
            yield s, i, m.log_time_ns, m.log_time_ns, obs
            continue
        # the sweep's stamp is the log time (the device clock, as for camera frames)
        cloud = dataclasses.replace(cloud, stamp_ns=m.log_time_ns)
        det = detect_sweep(
            s,
            cloud,
            backgrounds[s.name],
            rig.ball.radius_m,
            track=tracks[s.name],
            config=config,
            seed=i,
        )
        yield s, i, m.log_time_ns, det.stamp_ns, det.observation
