"""Ball trajectories through a rig's common view, in the reference frame.

* ``walk``: a person walking the ball through the volume: a smooth (C2 cubic
  spline) path through well-spread random waypoints, each seen whole by as many
  sensors as the rig allows, at a configurable speed. A rig with LiDARs is walked
  as its field instructions say (docs/lidar.md, moving the ball): where every 3D
  LiDAR puts at least :data:`LIDAR_MIN_BEAMS` beams on the ball, in the nearer
  :data:`WALK_NEAR_SHARE` of that view (with a 3D LiDAR), each waypoint on the other side of a
  dividing plane from the last: a 2D LiDAR's scan plane (taking the planes in turn),
  0.5 to :data:`WALK_SCAN_BAND` ball radii from it, so that the ball crosses every
  plane again and again at well-spread places and stays near it, where its scanner sees
  it (:func:`scan_planes`), else a level plane through the middle
  of the view (strokes up and down). On a rig without a view
  common to every camera (some camera sees none of the reference-view points that
  the most sensors see, e.g. a row of cameras along a corridor), the walk is a
  ``sweep`` instead, so that every camera gets the ball.
* ``sweep``: the ball carried along the rig's whole volume (the union of every
  camera's view, where >= 2 cameras see it whole), end to end and back, through
  random waypoints every ~0.5 m along the volume's long axis: every neighbouring
  pair of cameras shares frames. At least one end-to-end pass fits the duration
  (the ball moves faster than the speed asked if need be).
* ``grid``: a grid of stops, as in the paper's Figure 12: the ball is held still
  at each grid node (serpentine order) and carried between them.
* a waypoint file: text rows ``x y z`` (metres, reference frame; carried at
  ``speed_m_s``) or ``t_s x y z`` (times given), ``#`` comments.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ballcal.capture.camera import (
    project_points,
    ray_grid,
    ref_from_sensor_matrix,
    sensor_from_ref_matrix,
    sphere_rim_points,
)
from ballcal.capture.errors import CaptureError
from ballcal.schemas.rig import Rig, SensorSpec

F64 = npt.NDArray[np.float64]
TRAJECTORIES = ("walk", "grid", "sweep")
LIDAR_MIN_BEAMS = 4
"""A walk through a rig with 3D LiDARs keeps the ball where each puts at least this many
beams across it (:func:`beams_on_ball`), where the points seen so allow."""
WALK_STEP_M = (0.3, 2.0)
"""A LiDAR rig's walk moves this far (m) from one waypoint to the next, where it can."""
WALK_SCAN_BAND = 1.2
"""... and, with 2D LiDARs, keeps its waypoints within this many ball radii of a scan
plane (and at least half a radius from it, on its other side each time). A scanner sees
the ball only within one radius of its plane, and its heights best near the ball's poles
(a cut circle's radius changes fastest with the height there, ``dρ/dh = −h/ρ``): turning
just past one radius keeps the ball in view on most scans, at every height of the cut;
turning within 3 radii leaves it out of view on almost half of them and the scanner's
1σ out of its plane 2-3 times larger (``bench/lidar_presets.py --scan-band 3``;
docs/lidar.md, moving the ball)."""
WALK_NEAR_SHARE = 0.6
"""... and, with 3D LiDARs, within the nearest share of the points it may use (by the
distance to the farthest LiDAR)."""


@dataclass(frozen=True)
class Trajectory:
    """Ball centre over time. ``times_s``: (K,) knot times from 0; ``points_ref_m``:
    (K, 3) knots, reference frame; ``smooth``: cubic spline (else piecewise linear)."""

    kind: str
    times_s: F64
    points_ref_m: F64
    smooth: bool = False

    @property
    def duration_s(self) -> float:
        """Time of the last knot."""
        return float(self.times_s[-1])

    def position(self, t_s: F64 | float) -> F64:
        """(N, 3) ball centres (reference frame, metres) at times ``t_s`` (N,) seconds;
        held at the ends outside the knot range."""
        t = np.clip(np.atleast_1d(np.asarray(t_s, dtype=np.float64)), 0.0, self.duration_s)
        if self.smooth and len(self.times_s) >= 3:
            from scipy.interpolate import CubicSpline

            spline = CubicSpline(self.times_s, self.points_ref_m, bc_type="natural")
            return np.asarray(spline(t), dtype=np.float64)
        return np.stack(
            [np.interp(t, self.times_s, self.points_ref_m[:, i]) for i in range(3)], axis=1
        )


def whole_ball_visible(
    sensor: SensorSpec, centres_ref_m: F64, radius_m: float, *, margin_px: float = 1.0
) -> npt.NDArray[np.bool_]:
    """(N,) True where the whole ball (centres (N, 3), reference frame) lies inside
    the sensor's image with ``margin_px`` to spare and its centre within the
    sensor's working range."""
    c_ref = np.asarray(centres_ref_m, dtype=np.float64).reshape(-1, 3)
    m = sensor_from_ref_matrix(sensor)
    c = c_ref @ m[:3, :3].T + m[:3, 3]
    dist = np.linalg.norm(c, axis=1)
    lo, hi = sensor.working_range_m
    ok = (c[:, 2] > radius_m) & (dist >= lo) & (dist <= hi)
    w, h = sensor.width_px, sensor.height_px
    idx = np.flatnonzero(ok)
    if idx.size:
        rim = sphere_rim_points(c[idx], radius_m, 24)
        uv = project_points(sensor, rim.reshape(-1, 3)).reshape(idx.size, -1, 2)
        with np.errstate(invalid="ignore"):
            inside = (
                (uv[..., 0] >= margin_px - 0.5)
                & (uv[..., 0] <= w - 0.5 - margin_px)
                & (uv[..., 1] >= margin_px - 0.5)
                & (uv[..., 1] <= h - 0.5 - margin_px)
            )
        ok[idx] = inside.all(axis=1)
    return np.asarray(ok, dtype=bool)


def visibility_matrix(rig: Rig, centres_ref_m: F64, *, margin_px: float = 1.0) -> F64:
    """(N, S) whole-ball visibility of N centres for the rig's S sensors (as floats 0/1)."""
    cols = [
        whole_ball_visible(s, centres_ref_m, rig.ball.radius_m, margin_px=margin_px)
        for s in rig.sensors
        if s.modality.is_camera
    ]
    return np.stack(cols, axis=1).astype(np.float64)


def common_volume_samples(
    rig: Rig,
    rng: np.random.Generator,
    *,
    n: int = 3000,
    floor_y_m: float | None = None,
) -> tuple[F64, F64]:
    """Candidate ball centres in the reference sensor's view and how many sensors see
    each whole: ``(points (N, 3) reference frame, counts (N,))``. Points lie in
    the reference frustum at depths within its working range (capped at 8 m),
    above ``floor_y_m`` when given (y points down)."""
    ref = rig.sensor(rig.reference)
    r = rig.ball.radius_m
    lo, hi = ref.working_range_m
    hi = min(hi, 8.0, lo + 6.0)
    grid = ray_grid(ref)
    u = rng.uniform(0, ref.width_px - 1, n).round().astype(int)
    v = rng.uniform(0, ref.height_px - 1, n).round().astype(int)
    depth = rng.uniform(lo + r, hi - r, n)
    rays = np.stack([grid.x[v, u], grid.y[v, u], np.ones(n)], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    p_sensor = rays * depth[:, None]
    m = np.linalg.inv(sensor_from_ref_matrix(ref))
    pts = p_sensor @ m[:3, :3].T + m[:3, 3]
    if floor_y_m is not None:
        pts = pts[pts[:, 1] < floor_y_m - r - 0.05]
    counts = visibility_matrix(rig, pts, margin_px=2.0).sum(axis=1)
    return pts, counts


def union_volume_samples(
    rig: Rig,
    rng: np.random.Generator,
    *,
    n: int = 6000,
    floor_y_m: float | None = None,
) -> tuple[F64, F64]:
    """Candidate ball centres anywhere in any camera's view and how many sensors see
    each whole: ``(points (N, 3) reference frame, counts (N,))``. ``n`` points split
    evenly over the cameras, each in that camera's frustum at distances within its
    working range (capped at 8 m), above ``floor_y_m`` when given (y points down)."""
    r = rig.ball.radius_m
    cams = [s for s in rig.sensors if s.modality.is_camera]
    k = max(1, n // max(1, len(cams)))
    chunks = []
    for s in cams:
        lo, hi = s.working_range_m
        hi = min(hi, 8.0, lo + 6.0)
        grid = ray_grid(s)
        u = rng.uniform(0, s.width_px - 1, k).round().astype(int)
        v = rng.uniform(0, s.height_px - 1, k).round().astype(int)
        dist = rng.uniform(lo + r, max(hi - r, lo + r), k)
        rays = np.stack([grid.x[v, u], grid.y[v, u], np.ones(k)], axis=1)
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        m = np.linalg.inv(sensor_from_ref_matrix(s))
        ok = grid.valid[v, u]
        chunks.append(((rays * dist[:, None]) @ m[:3, :3].T + m[:3, 3])[ok])
    pts = np.concatenate(chunks) if chunks else np.zeros((0, 3))
    if floor_y_m is not None:
        pts = pts[pts[:, 1] < floor_y_m - r - 0.05]
    counts = visibility_matrix(rig, pts, margin_px=2.0).sum(axis=1)
    return pts, counts


def _good_points(rig: Rig, rng: np.random.Generator, floor_y_m: float | None) -> F64:
    pts, counts = common_volume_samples(rig, rng, floor_y_m=floor_y_m)
    if pts.size == 0 or counts.max() < 1:
        raise CaptureError(
            f"rig {rig.name}: no ball position inside the reference sensor's view is seen "
            "whole by any sensor; check the poses and working ranges"
        )
    n_cam = sum(1 for s in rig.sensors if s.modality.is_camera)
    need = counts.max()
    good = pts[counts >= need]
    if len(good) < 30 and need > 1:
        good = pts[counts >= need - 1]
    del n_cam
    return np.asarray(good, dtype=np.float64)


def scan_planes(rig: Rig) -> list[tuple[F64, float]]:
    """Every ``lidar2d`` sensor's scan plane in the reference frame as ``(unit normal
    (3,), offset m)``: a point ``x`` is at height ``normal · x − offset`` above it."""
    out = []
    for s in rig.sensors:
        if s.modality.value != "lidar2d":
            continue
        m = np.linalg.inv(sensor_from_ref_matrix(s))  # ref_from_sensor
        normal = np.asarray(m[:3, 2], dtype=np.float64)
        out.append((normal, float(normal @ m[:3, 3])))
    return out


def walk(
    rig: Rig,
    duration_s: float,
    *,
    seed: int = 0,
    speed_m_s: float = 0.6,
    floor_y_m: float | None = None,
    max_height_m: float | None = None,
    near_share: float = WALK_NEAR_SHARE,
    scan_band: float = WALK_SCAN_BAND,
) -> Trajectory:
    """A smooth random walk through the common view lasting ``duration_s``.
    ``near_share``: a rig with a 3D LiDAR walks the nearest share of the view (1: all).
    ``scan_band``: a rig with 2D LiDARs turns within this many ball radii of a scan plane.
    ``max_height_m``: a rig with LiDARs keeps its waypoints within this distance of the
    dividing plane(s) (default: the whole view; a thin walk is for measuring what
    height spread is worth)."""
    rng = np.random.default_rng([seed, 3])
    good = _good_points(rig, rng, floor_y_m)
    if not visibility_matrix(rig, good, margin_px=2.0).any(axis=0).all():
        # a camera sees none of the best-seen points: no common view, sweep the union
        return sweep(rig, duration_s, seed=seed, speed_m_s=speed_m_s, floor_y_m=floor_y_m)
    if any(s.modality.is_lidar for s in rig.sensors):
        return _lidar_walk(
            rig, good, duration_s, rng, speed_m_s, max_height_m, near_share, scan_band
        )
    centre = np.median(good, axis=0)
    start = good[np.argmin(np.linalg.norm(good - centre, axis=1))]
    knots = [start]
    times = [0.0]
    planes = scan_planes(rig)
    r = rig.ball.radius_m
    turn = 0
    while times[-1] < duration_s + 1.0:
        cur = knots[-1]
        d = np.linalg.norm(good - cur, axis=1)
        band = np.flatnonzero((d > 0.5) & (d < 1.6))
        if band.size == 0:
            band = np.argsort(d)[-max(1, len(d) // 4) :]
        if planes:  # across the next scan plane, near it
            normal, offset = planes[turn % len(planes)]
            turn += 1
            h = good @ normal - offset
            h_cur = float(cur @ normal - offset)
            other = (np.sign(h) != np.sign(h_cur)) & (np.abs(h) > 0.5 * r) & (np.abs(h) < 3 * r)
            cross = np.flatnonzero(other & (d > 0.3) & (d < 2.0))
            if cross.size:
                band = cross
        cand = rng.choice(band, size=min(40, band.size), replace=False)
        prev = np.array(knots)
        spread = np.min(np.linalg.norm(good[cand][:, None, :] - prev[None], axis=2), axis=1)
        nxt = good[cand[int(np.argmax(spread))]]
        times.append(times[-1] + float(np.linalg.norm(nxt - cur)) / speed_m_s)
        knots.append(nxt)
    return Trajectory("walk", np.array(times), np.array(knots), smooth=True)


def beams_on_ball(sensor: SensorSpec, centres_ref_m: F64, radius_m: float) -> npt.NDArray[np.int64]:
    """(N,) how many of a 3D LiDAR's beams cross a ball of ``radius_m`` at each centre
    (N, 3; reference frame) well inside its silhouette (within 0.8 of its angular
    radius of the centre's elevation); 0 where the centre is outside the LiDAR's range."""
    spec = sensor.lidar
    if spec is None or sensor.modality.value != "lidar3d":
        raise CaptureError(f"sensor {sensor.name}: a {sensor.modality.value} is not a 3D LiDAR")
    m = sensor_from_ref_matrix(sensor)
    c = np.asarray(centres_ref_m, dtype=np.float64).reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
    dist = np.linalg.norm(c, axis=1)
    el = np.arcsin(np.clip(c[:, 2] / np.maximum(dist, 1e-9), -1.0, 1.0))
    half = 0.8 * np.arcsin(np.clip(radius_m / np.maximum(dist, 1e-9), 0.0, 1.0))
    beams = np.deg2rad(np.asarray(spec.elevations_deg, dtype=np.float64))
    n = (np.abs(beams[None, :] - el[:, None]) < half[:, None]).sum(axis=1)
    in_range = (dist > radius_m + spec.min_range_m) & (dist < spec.max_range_m)
    return np.asarray(np.where(in_range, n, 0), dtype=np.int64)


def _lidar_walk(
    rig: Rig,
    good: F64,
    duration_s: float,
    rng: np.random.Generator,
    speed_m_s: float,
    max_height_m: float | None,
    near_share: float,
    scan_band: float = WALK_SCAN_BAND,
) -> Trajectory:
    """The walk of a rig with LiDARs (see :func:`walk`)."""
    r = rig.ball.radius_m
    planes = scan_planes(rig)
    band_h = scan_band * r  # near a scan plane: its scanner sees the ball only there

    def usable(pts: F64) -> bool:
        """Enough points to walk, on both sides of every scan plane within the band."""
        if len(pts) < 30:
            return False
        for normal, offset in planes:
            h = pts @ normal - offset
            band = (np.abs(h) > 0.5 * r) & (np.abs(h) < band_h)
            if min(int((band & (h > 0)).sum()), int((band & (h < 0)).sum())) < 10:
                return False
        return True

    # each narrowing is kept only where the 2D LiDARs' planes can still be crossed
    lidars3d = [s for s in rig.sensors if s.modality.value == "lidar3d"]
    if lidars3d:  # where every 3D LiDAR puts LIDAR_MIN_BEAMS beams on the ball
        beams = np.stack([beams_on_ball(s, good, r) for s in lidars3d], axis=1)
        seen = (beams >= LIDAR_MIN_BEAMS).sum(axis=1)
        keep = good[seen == seen.max()]
        if usable(keep):
            good = keep
    # the nearer part of the view, for 3D LiDARs: such a pose at its origin is the ball's
    # positions extrapolated back over their range, with detections whose noise grows
    # with it (a 2D LiDAR's needs crossings spread over its plane: the whole view)
    if lidars3d:
        lidar_at = np.array(
            [ref_from_sensor_matrix(s)[:3, 3] for s in rig.sensors if s.modality.is_lidar]
        )
        reach = np.linalg.norm(good[:, None, :] - lidar_at[None], axis=2).max(axis=1)
        near_view = good[reach <= np.quantile(reach, min(max(near_share, 0.0), 1.0))]
        if usable(near_view):
            good = near_view
    if not planes:  # one level plane through the middle of the view: the LiDARs' up
        band_h = math.inf
        up = np.sum([ref_from_sensor_matrix(s)[:3, 2] for s in lidars3d], axis=0)
        up = up / max(float(np.linalg.norm(up)), 1e-12)
        planes = [(up, float(np.median(good @ up)))]
    if max_height_m is not None:
        near = np.all([np.abs(good @ n - o) < max_height_m for n, o in planes], axis=0)
        if near.sum() < 30:
            raise CaptureError(
                f"rig {rig.name}: walk within {max_height_m} m of the dividing plane: only "
                f"{int(near.sum())} of the points the walk may use are that near it"
            )
        good = good[near]
    centre = np.median(good, axis=0)
    start = good[np.argmin(np.linalg.norm(good - centre, axis=1))]
    knots = [start]
    times = [0.0]
    turn = 0
    while times[-1] < duration_s + 1.0:
        cur = knots[-1]
        normal, offset = planes[turn % len(planes)]
        turn += 1
        d = np.linalg.norm(good - cur, axis=1)
        h = good @ normal - offset
        h_cur = float(cur @ normal - offset)
        other = (np.sign(h) != np.sign(h_cur)) & (np.abs(h) > 0.5 * r) & (np.abs(h) < band_h)
        band = np.flatnonzero(other & (d > WALK_STEP_M[0]) & (d < WALK_STEP_M[1]))
        if band.size == 0:
            band = np.flatnonzero(other)
        if band.size == 0:
            band = np.argsort(d)[-max(1, len(d) // 4) :]
        cand = rng.choice(band, size=min(40, band.size), replace=False)
        prev = np.array(knots)
        spread = np.min(np.linalg.norm(good[cand][:, None, :] - prev[None], axis=2), axis=1)
        nxt = good[cand[int(np.argmax(spread))]]
        times.append(times[-1] + float(np.linalg.norm(nxt - cur)) / speed_m_s)
        knots.append(nxt)
    return Trajectory("walk", np.array(times), np.array(knots), smooth=True)


def sweep(
    rig: Rig,
    duration_s: float,
    *,
    seed: int = 0,
    speed_m_s: float = 0.6,
    floor_y_m: float | None = None,
    step_m: float = 0.5,
    min_sensors: int = 2,
) -> Trajectory:
    """The ball carried end to end along the rig's whole volume and back (see the
    module docstring) for ``duration_s``: one random waypoint per ``step_m`` along the
    long axis of the points that >= ``min_sensors`` cameras see whole (fewer if no
    point is seen by that many), each within ~1.2 m of the previous one."""
    rng = np.random.default_rng([seed, 7])
    pts, counts = union_volume_samples(rig, rng, floor_y_m=floor_y_m)
    if pts.size == 0 or counts.max() < 1:
        raise CaptureError(
            f"rig {rig.name}: no ball position is seen whole by any sensor; check the poses "
            "and working ranges"
        )
    good = pts[counts >= min(min_sensors, counts.max())]
    mean = good.mean(axis=0)
    axis = np.linalg.svd(good - mean, full_matrices=False)[2][0]
    s = (good - mean) @ axis
    nbins = max(2, int(np.ceil((s.max() - s.min()) / step_m)))
    edges = np.linspace(s.min(), s.max(), nbins + 1)
    which = np.clip(np.searchsorted(edges, s, side="right") - 1, 0, nbins - 1)
    bins = [np.flatnonzero(which == b) for b in range(nbins)]
    bins = [b for b in bins if b.size]

    seen_by = counts[counts >= min(min_sensors, counts.max())]
    n_pick = 0

    def pick(members: npt.NDArray[np.int64], cur: F64 | None) -> F64:
        nonlocal n_pick
        if cur is not None:
            near = members[np.linalg.norm(good[members] - cur, axis=1) < 0.9]
            members = near if near.size else members
        n_pick += 1
        if n_pick % 2 == 0:  # every other waypoint where the most cameras see the ball
            members = members[seen_by[members] == seen_by[members].max()]
        return np.asarray(good[int(rng.choice(members))], dtype=np.float64)

    # two waypoints in the end bin at the start and at each turn: the ends of the
    # volume get as much time as its middle
    knots = [pick(bins[0], None)]
    for members in [*bins, bins[-1]]:
        nxt = pick(members, knots[-1])
        if np.linalg.norm(nxt - knots[-1]) > 1e-3:  # a repeated point is no knot (spline)
            knots.append(nxt)
    pass_len = float(np.linalg.norm(np.diff(np.array(knots), axis=0), axis=1).sum())
    speed = max(speed_m_s, pass_len / max(duration_s, 1e-9))  # one whole pass fits
    times = [0.0]
    for p, q in itertools.pairwise(knots):
        times.append(times[-1] + float(np.linalg.norm(q - p)) / speed)
    order = list(range(len(bins)))
    while times[-1] < duration_s + 1.0:
        order = order[::-1]
        for i in [*order[1:], order[-1]]:
            nxt = pick(bins[i], knots[-1])
            if np.linalg.norm(nxt - knots[-1]) <= 1e-3:
                continue
            times.append(times[-1] + float(np.linalg.norm(nxt - knots[-1])) / speed)
            knots.append(nxt)
            if times[-1] >= duration_s + 1.0:
                break
    return Trajectory("sweep", np.array(times), np.array(knots), smooth=True)


def grid(
    rig: Rig,
    duration_s: float,
    *,
    seed: int = 0,
    speed_m_s: float = 0.6,
    shape: tuple[int, int, int] = (4, 3, 3),
    floor_y_m: float | None = None,
) -> Trajectory:
    """Stops on an axis-aligned grid (reference frame) inside the common view, visited
    in serpentine order; the dwell at each stop fills ``duration_s`` (the ball moves
    faster than ``speed_m_s`` if the grid would not fit otherwise)."""
    rng = np.random.default_rng([seed, 5])
    good = _good_points(rig, rng, floor_y_m)
    lo0 = np.percentile(good, 10, axis=0)
    hi0 = np.percentile(good, 90, axis=0)
    mid, half = (lo0 + hi0) / 2, (hi0 - lo0) / 2
    pts = np.zeros((0, 3))
    for f in np.linspace(1.0, 0.3, 15):  # shrink the grid until (nearly) all of it is seen
        pts = _grid_nodes(mid - f * half, mid + f * half, shape)
        vis = visibility_matrix(rig, pts, margin_px=2.0).sum(axis=1)
        if (vis >= max(1.0, vis.max() - 1)).mean() >= 0.95:
            break
    vis = visibility_matrix(rig, pts, margin_px=2.0).sum(axis=1)
    pts = pts[vis >= max(1.0, vis.max() - 1)]
    dist = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    # visit every stop within the duration: move faster if need be (60 % of the time moving)
    speed = max(speed_m_s, float(dist.sum()) / (0.6 * duration_s))
    travel = dist / speed
    dwell = max(0.2, (duration_s - float(travel.sum())) / len(pts))
    times = [0.0]
    knots = [pts[0]]
    for i, p in enumerate(pts):
        if i > 0:
            times.append(times[-1] + float(travel[i - 1]))
            knots.append(p)
        times.append(times[-1] + dwell)
        knots.append(p)
    return Trajectory("grid", np.array(times), np.array(knots), smooth=False)


def _grid_nodes(lo: F64, hi: F64, shape: tuple[int, int, int]) -> F64:
    """Nodes of an axis-aligned grid in serpentine order (each move is to a neighbour)."""
    axes = [np.linspace(lo[i], hi[i], shape[i]) for i in range(3)]
    nodes: list[list[float]] = []
    for k, z in enumerate(axes[2]):
        ys = axes[1] if k % 2 == 0 else axes[1][::-1]
        for j, y in enumerate(ys):
            xs = axes[0] if (j + k) % 2 == 0 else axes[0][::-1]
            nodes.extend([float(x), float(y), float(z)] for x in xs)
    return np.array(nodes)


def from_file(path: str | Path, *, speed_m_s: float = 0.6) -> Trajectory:
    """Waypoints from a text file (see the module docstring)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise CaptureError(f"{p}: cannot read waypoint file: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise CaptureError(f"{p}: not a waypoint text file (not UTF-8 text)") from exc
    rows: list[list[float]] = []
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].replace(",", " ").strip()
        if not line:
            continue
        try:
            vals = [float(v) for v in line.split()]
        except ValueError as exc:
            raise CaptureError(f"{p}:{lineno}: expected numbers 'x y z' or 't_s x y z'") from exc
        if not all(math.isfinite(v) for v in vals):
            raise CaptureError(f"{p}:{lineno}: expected finite numbers, got {line!r}")
        if len(vals) not in (3, 4) or (rows and len(vals) != len(rows[0])):
            raise CaptureError(
                f"{p}:{lineno}: expected 3 (x y z) or 4 (t_s x y z) numbers on every row, "
                f"got {len(vals)}"
            )
        rows.append(vals)
    if len(rows) < 2:
        raise CaptureError(f"{p}: expected at least 2 waypoints, got {len(rows)}")
    arr = np.array(rows)
    if arr.shape[1] == 4:
        times = arr[:, 0] - arr[0, 0]
        if np.any(np.diff(times) < 0):
            raise CaptureError(f"{p}: waypoint times must not decrease")
        pts = arr[:, 1:]
    else:
        pts = arr
        times = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        times /= speed_m_s
    return Trajectory(f"file:{p.name}", times, pts, smooth=False)


def make_trajectory(
    rig: Rig,
    spec: str,
    duration_s: float,
    *,
    seed: int = 0,
    speed_m_s: float = 0.6,
    floor_y_m: float | None = None,
) -> Trajectory:
    """``walk``, ``grid``, ``sweep`` or a waypoint file path."""
    if not math.isfinite(speed_m_s) or speed_m_s <= 0:
        raise CaptureError(f"trajectory speed {speed_m_s} m/s: expected a positive finite speed")
    if spec == "walk":
        return walk(rig, duration_s, seed=seed, speed_m_s=speed_m_s, floor_y_m=floor_y_m)
    if spec == "grid":
        return grid(rig, duration_s, seed=seed, speed_m_s=speed_m_s, floor_y_m=floor_y_m)
    if spec == "sweep":
        return sweep(rig, duration_s, seed=seed, speed_m_s=speed_m_s, floor_y_m=floor_y_m)
    if Path(spec).is_file():
        return from_file(spec, speed_m_s=speed_m_s)
    raise CaptureError(
        f"trajectory {spec!r}: expected walk, grid or a waypoint file (no such file), or sweep"
    )
