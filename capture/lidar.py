"""Simulated LiDARs: a spinning multi-beam 3D LiDAR and a planar 2D scanner.

Rays are cast analytically against the same scene as the cameras (the room's walls,
floor and ceiling, the clutter boxes and distractor balls of :class:`capture.Scene`)
and against the moving ball. Sensor frame (ROS convention): x forward, y left, z up.
Column ``c`` of a sweep is sampled at ``t_c = c / (C · rate)`` (3D: one revolution
per period) or ``t_c = c · step / (360° · rate)`` (2D: a mirror turning once per
period) after the sweep's stamp, and the ball is placed where it is at ``t_c``, so a
moving ball is skewed as on a real spinning sensor.

Returns carry Gaussian range noise (``LidarSpec.range_noise_m``), are lost with
probability ``dropout`` or outside ``[min_range_m, max_range_m]``, and a beam whose
footprint (``beam_divergence_mrad`` wide) straddles the ball's silhouette returns,
with probability ``mixed_pixels``, a range between the ball's and the background's,
weighted by the fraction of the footprint on the ball (a mixed pixel).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.capture.camera import ref_from_sensor_matrix, sensor_key
from ballcal.capture.errors import CaptureError
from ballcal.capture.scene import Scene
from ballcal.capture.trajectory import Trajectory
from ballcal.schemas.rig import LidarSpec, Modality, SensorSpec

F64 = npt.NDArray[np.float64]

BALL_REFLECTIVITY = 0.9
"""Intensity of a head-on return from the ball (the background returns 0.3 · cos)."""

BACKGROUND_REFLECTIVITY = 0.3


def lidar_of(sensor: SensorSpec) -> LidarSpec:
    """The sensor's :class:`LidarSpec`; a ``CaptureError`` for a camera."""
    if sensor.lidar is None or not sensor.modality.is_lidar:
        raise CaptureError(f"sensor {sensor.name}: a {sensor.modality.value} is not a LiDAR")
    return sensor.lidar


def ray_directions(spec: LidarSpec) -> F64:
    """(B, C, 3) unit ray directions in the sensor frame, beam-major."""
    el = spec.elevations_rad[:, None]
    az = spec.azimuths_rad[None, :]
    return np.stack(
        np.broadcast_arrays(np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)),
        axis=-1,
    )


def column_times_s(sensor: SensorSpec) -> F64:
    """(C,) sample time of every column after the sweep's stamp, seconds."""
    spec = lidar_of(sensor)
    period = 1.0 / sensor.frame_rate_hz
    c = np.arange(spec.columns, dtype=np.float64)
    if sensor.modality is Modality.LIDAR3D:
        return c * period / spec.columns
    return c * spec.azimuth_step_deg / 360.0 * period


def ray_sphere(origin: F64, d: F64, centre: F64, radius_m: float) -> tuple[F64, F64, F64]:
    """Intersections of unit rays with a sphere.

    ``origin``: (3,) or (N, 3); ``d``: (N, 3) unit directions; ``centre``: (3,) or
    (N, 3). Returns ``(t (N,) first hit along the ray, inf on a miss or behind,
    tca (N,) ray parameter of the closest approach, miss (N,) closest distance from
    the centre to the ray)``.
    """
    p = np.asarray(centre, dtype=np.float64) - np.asarray(origin, dtype=np.float64)
    tca = np.einsum("...i,...i->...", np.broadcast_to(p, d.shape), d)
    d2 = np.maximum(np.einsum("...i,...i->...", p, p) - tca * tca, 0.0)
    half = np.sqrt(np.maximum(radius_m * radius_m - d2, 0.0))
    t = tca - half
    ok = (d2 <= radius_m * radius_m) & (t > 1e-9)
    return np.where(ok, t, np.inf), tca, np.sqrt(d2)


def cast_static(scene: Scene, origin: F64, d: F64) -> F64:
    """(N,) range (m) along unit rays ``d`` (N, 3) from ``origin`` (3,) (both in the
    reference frame) to the scene's room, boxes and distractor balls; inf where none."""
    lo, hi = scene.room_lo_m, scene.room_hi_m
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axes = np.where(d > 0, (hi - origin) / d, (lo - origin) / d)
    t_axes = np.where(np.abs(d) < 1e-12, np.inf, t_axes)
    t = t_axes.min(axis=1)
    inside = bool(np.all(origin > lo) and np.all(origin < hi))
    if not inside:
        t = np.full(d.shape[0], np.inf)
    for box in scene.boxes:
        blo, bhi = np.asarray(box.lo_m), np.asarray(box.hi_m)
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (blo - origin) / d
            t2 = (bhi - origin) / d
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        sel = (tmin <= tmax) & (tmin > 1e-6) & (tmin < t)
        t = np.where(sel, tmin, t)
    for sph in scene.spheres:
        ts, _, _ = ray_sphere(origin, d, np.asarray(sph.centre_m), sph.radius_m)
        t = np.minimum(t, ts)
    return np.asarray(t, dtype=np.float64)


def static_ranges(scene: Scene, sensor: SensorSpec) -> F64:
    """(B, C) background range of every ray (cached in the scene per sensor)."""
    spec = lidar_of(sensor)
    key = (*sensor_key(sensor), spec)
    hit = scene.lidar_ranges.get(key)
    if hit is not None:
        return hit
    m = ref_from_sensor_matrix(sensor)
    d = ray_directions(spec).reshape(-1, 3) @ m[:3, :3].T
    r = cast_static(scene, m[:3, 3], d).reshape(spec.beams, spec.columns)
    scene.lidar_ranges[key] = r
    return r


@dataclass(frozen=True, eq=False)
class Sweep:
    """One simulated sweep (3D) or scan (2D), sensor frame.

    ``ranges_m``: (B, C) measured range per ray, NaN where no return; ``on_ball``:
    (B, C) the return comes from the ball (mixed ones included); ``mixed``: (B, C) a
    mixed ball/background return; ``t_ns``: (C,) column times after the stamp;
    ``ball_sensor_m``: (C, 3) the true ball centre at each column time (sensor frame).
    """

    sensor: str
    ranges_m: F64
    on_ball: npt.NDArray[np.bool_]
    mixed: npt.NDArray[np.bool_]
    t_ns: npt.NDArray[np.int64]
    directions: F64
    ball_sensor_m: F64
    intensity: F64

    def points(self) -> tuple[F64, F64, npt.NDArray[np.int64], npt.NDArray[np.int64]]:
        """The valid returns: ``(xyz (N, 3) m, intensity (N,), ring (N,), t_ns (N,))``."""
        ok = np.isfinite(self.ranges_m)
        b, c = np.nonzero(ok)
        xyz = self.directions[b, c] * self.ranges_m[b, c][:, None]
        return xyz, self.intensity[b, c], b.astype(np.int64), self.t_ns[c]

    @property
    def ball_points(self) -> int:
        """Valid returns from the ball."""
        return int((self.on_ball & np.isfinite(self.ranges_m)).sum())

    @property
    def ball_time_ns(self) -> int | None:
        """Mean time (after the stamp) of the ball's valid returns; None without any."""
        sel = self.on_ball & np.isfinite(self.ranges_m)
        if not sel.any():
            return None
        _, c = np.nonzero(sel)
        return round(float(self.t_ns[c].mean()))


def simulate_sweep(
    sensor: SensorSpec,
    scene: Scene | None,
    ball_ref_m: F64,
    radius_m: float,
    rng: np.random.Generator,
    *,
    noise: bool = True,
) -> Sweep:
    """Simulate one sweep of a LiDAR.

    ``ball_ref_m``: (C, 3) the ball centre (reference frame, m) at each column's time
    (:func:`column_times_s`), or (3,) for a ball at rest; ``scene``: the static
    background (None: nothing but the ball). ``noise=False`` gives exact ranges,
    no dropouts and no mixed returns (the geometry tests' truth).
    """
    spec = lidar_of(sensor)
    n_b, n_c = spec.beams, spec.columns
    m = ref_from_sensor_matrix(sensor)
    rot, origin = m[:3, :3], m[:3, 3]
    dirs = ray_directions(spec)
    ball = np.broadcast_to(np.asarray(ball_ref_m, dtype=np.float64), (n_c, 3))
    ball_s = (ball - origin) @ rot  # sensor frame, per column
    bg = (
        static_ranges(scene, sensor)
        if scene is not None
        else np.full((n_b, n_c), np.inf, dtype=np.float64)
    )
    ranges = bg.copy()
    on_ball = np.zeros((n_b, n_c), dtype=bool)
    mixed = np.zeros((n_b, n_c), dtype=bool)
    intensity = np.full((n_b, n_c), BACKGROUND_REFLECTIVITY)
    div = spec.beam_divergence_mrad * 1e-3
    # columns whose azimuth is near the ball's (a quick cull; exact test below)
    dist = np.linalg.norm(ball_s, axis=1)
    ball_az = np.arctan2(ball_s[:, 1], ball_s[:, 0])
    horiz = np.hypot(ball_s[:, 0], ball_s[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):
        half = np.where(
            horiz > radius_m,
            np.arcsin(np.clip(radius_m / np.maximum(horiz, 1e-12), 0, 1)),
            np.pi,
        )
    half = half + div + np.deg2rad(abs(spec.azimuth_step_deg))
    daz = np.angle(np.exp(1j * (spec.azimuths_rad - ball_az)))
    cols = np.flatnonzero((np.abs(daz) <= half) & (dist > 1e-6))
    if cols.size:
        d = dirs[:, cols]  # (B, k, 3)
        centre = np.broadcast_to(ball_s[cols][None], d.shape)
        t, tca, miss = ray_sphere(np.zeros(3), d.reshape(-1, 3), centre.reshape(-1, 3), radius_m)
        t, tca, miss = (a.reshape(n_b, cols.size) for a in (t, tca, miss))
        bgc = bg[:, cols]
        hit = t < bgc
        r = np.where(hit, t, bgc)
        on = hit.copy()
        if noise and spec.mixed_pixels > 0 and div > 0:
            w = np.maximum(tca, 0.0) * div  # footprint diameter at the ball
            frac = np.clip((radius_m + 0.5 * w - miss) / np.maximum(w, 1e-12), 0.0, 1.0)
            edge = (frac > 0.0) & (frac < 1.0) & (tca > 0) & np.isfinite(bgc) & (tca < bgc)
            pick = edge & (rng.random(edge.shape) < spec.mixed_pixels)
            r_ball = np.where(np.isfinite(t), t, tca)
            with np.errstate(invalid="ignore"):  # inf background off the edge
                r = np.where(pick, frac * r_ball + (1.0 - frac) * bgc, r)
            mixed[:, cols] = pick
            on = on | pick
        ranges[:, cols] = r
        on_ball[:, cols] = on
        # Lambertian-ish intensity: cos of the incidence on the ball
        p = d * np.where(np.isfinite(r), r, 0.0)[..., None]
        nrm = p - centre
        nrm /= np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-12)
        cos_i = np.clip(-np.einsum("bki,bki->bk", nrm, d), 0.0, 1.0)
        intensity[:, cols] = np.where(on, BALL_REFLECTIVITY * cos_i, BACKGROUND_REFLECTIVITY)
    if noise:
        ranges = ranges + rng.normal(0.0, spec.range_noise_m, ranges.shape)
        lost = rng.random(ranges.shape) < spec.dropout
        ranges[lost] = np.inf
    ranges = np.where(
        np.isfinite(ranges) & (ranges >= spec.min_range_m) & (ranges <= spec.max_range_m),
        ranges,
        np.nan,
    )
    t_ns = np.round(column_times_s(sensor) * 1e9).astype(np.int64)
    return Sweep(
        sensor=sensor.name,
        ranges_m=ranges,
        on_ball=on_ball,
        mixed=mixed,
        t_ns=t_ns,
        directions=dirs,
        ball_sensor_m=ball_s,
        intensity=intensity,
    )


def sweep_message(sensor: SensorSpec, sweep: Sweep, stamp_ns: int) -> Any:
    """The log message of a sweep: ``foxglove.PointCloud`` (3D) or ``foxglove.LaserScan``
    (2D, NaN where no return), stamped at the sweep's start."""
    from ballcal.schemas.messages import laser_scan, point_cloud

    spec = lidar_of(sensor)
    if sensor.modality is Modality.LIDAR3D:
        xyz, inten, ring, t_ns = sweep.points()
        return point_cloud(xyz, sensor.frame_id, stamp_ns, intensity=inten, ring=ring, t_ns=t_ns)
    az = spec.azimuths_rad
    return laser_scan(
        sweep.ranges_m[0],
        sensor.frame_id,
        stamp_ns,
        start_angle_rad=float(az[0]),
        end_angle_rad=float(az[-1]),
        intensities=np.where(np.isfinite(sweep.ranges_m[0]), sweep.intensity[0], 0.0),
    )


def ball_positions(sensor: SensorSpec, traj: Trajectory, sweep_start_s: float) -> F64:
    """(C, 3) the ball centre (reference frame) at each column time of a sweep that
    starts at ``sweep_start_s`` (seconds from the trajectory's start)."""
    return traj.position(sweep_start_s + column_times_s(sensor))


def ball_crossing_s(sensor: SensorSpec, traj: Trajectory, sweep_start_s: float) -> float | None:
    """Time (s after ``sweep_start_s``) at which the sweep's azimuth passes the ball's
    centre, or None when the ball's azimuth is outside a 2D scanner's angle range."""
    spec = lidar_of(sensor)
    m = ref_from_sensor_matrix(sensor)
    times = column_times_s(sensor)
    az = spec.azimuths_rad
    t = 0.0
    for _ in range(3):
        p = (traj.position(sweep_start_s + t)[0] - m[:3, 3]) @ m[:3, :3]
        a = float(np.arctan2(p[1], p[0]))
        if sensor.modality is Modality.LIDAR2D and not az[0] <= a <= az[-1]:
            return None
        c = float(np.angle(np.exp(1j * (a - az[0])))) % (2 * np.pi)
        c_idx = c / np.deg2rad(spec.azimuth_step_deg)
        t = float(np.interp(c_idx, np.arange(times.size), times))
    return t
