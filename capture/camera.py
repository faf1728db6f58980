"""Camera geometry of a rig sensor: distortion, projection and per-pixel rays.

Frames are OpenCV optical frames (x right, y down, z forward), metres.
Normalised coordinates ``(x, y)`` are the undistorted pinhole coordinates
``(X/Z, Y/Z)``; pixel coordinates have (0, 0) at the centre of the top-left
pixel (the OpenCV convention). Distortion follows OpenCV exactly for
``plumb_bob``, ``rational_polynomial`` and ``equidistant`` (fisheye).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import numpy.typing as npt

from ballcal.schemas.rig import DistortionModel, SensorSpec

F64 = npt.NDArray[np.float64]


def sensor_key(sensor: SensorSpec) -> tuple[object, ...]:
    """A hashable key of a sensor's geometry (intrinsics, distortion, pose)."""
    pose = sensor.ref_from_sensor
    return (
        sensor.name,
        sensor.width_px,
        sensor.height_px,
        sensor.distortion_model.value,
        tuple(float(v) for v in sensor.camera_matrix.ravel()),
        tuple(float(v) for v in sensor.distortion_coefficients),
        None if pose is None else (pose.t_m, pose.quat_xyzw),
    )


def ref_from_sensor_matrix(sensor: SensorSpec) -> F64:
    """(4, 4) ``ref_from_sensor`` of the sensor (identity when the rig gives no pose)."""
    if sensor.ref_from_sensor is None:
        return np.eye(4)
    return sensor.ref_from_sensor.matrix


def sensor_from_ref_matrix(sensor: SensorSpec) -> F64:
    """(4, 4) ``sensor_from_ref``: maps reference-frame points into the sensor frame."""
    m = ref_from_sensor_matrix(sensor)
    out = np.eye(4)
    out[:3, :3] = m[:3, :3].T
    out[:3, 3] = -m[:3, :3].T @ m[:3, 3]
    return out


def distort(sensor: SensorSpec, x: F64, y: F64) -> tuple[F64, F64]:
    """Apply the sensor's distortion to normalised coordinates (any equal shapes)."""
    d = sensor.distortion_coefficients
    model = sensor.distortion_model
    if model is DistortionModel.NONE or d.size == 0:
        return x, y
    if model is DistortionModel.EQUIDISTANT:
        r = np.hypot(x, y)
        theta = np.arctan(r)
        t2 = theta * theta
        theta_d = theta * (1 + t2 * (d[0] + t2 * (d[1] + t2 * (d[2] + t2 * d[3]))))
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.where(r > 1e-12, theta_d / np.where(r > 1e-12, r, 1.0), 1.0)
        return x * scale, y * scale
    k1, k2, p1, p2, k3 = d[0], d[1], d[2], d[3], d[4]
    r2 = x * x + y * y
    radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    if model is DistortionModel.RATIONAL_POLYNOMIAL:
        k4, k5, k6 = d[5], d[6], d[7]
        radial = radial / (1 + r2 * (k4 + r2 * (k5 + r2 * k6)))
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    return xd, yd


def normalised_to_pixels(sensor: SensorSpec, x: F64, y: F64) -> tuple[F64, F64]:
    """Distort normalised coordinates and apply K: pixel (u, v)."""
    k = sensor.camera_matrix
    xd, yd = distort(sensor, x, y)
    return k[0, 0] * xd + k[0, 1] * yd + k[0, 2], k[1, 1] * yd + k[1, 2]


def project_points(sensor: SensorSpec, points_sensor_m: F64) -> F64:
    """(N, 2) pixels of (N, 3) points in the sensor frame; NaN behind the camera or
    beyond the image's field of view (where a distortion polynomial folds back)."""
    p = np.asarray(points_sensor_m, dtype=np.float64).reshape(-1, 3)
    z = p[:, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        x = p[:, 0] / z
        y = p[:, 1] / z
    u, v = normalised_to_pixels(sensor, x, y)
    out = np.stack([u, v], axis=1)
    grid = ray_grid(sensor)
    bad = (z <= 1e-9) | (np.hypot(x, y) > grid.max_radius * 1.02)
    out[bad] = np.nan
    return out


def undistort_pixels(
    sensor: SensorSpec, u: F64, v: F64, *, iterations: int = 30
) -> tuple[F64, F64, npt.NDArray[np.bool_]]:
    """Normalised (x, y) of pixels (u, v): OpenCV's iterative undistortion as a start
    (``plumb_bob``/``rational_polynomial``), then Gauss-Newton on the exact model for
    every pixel that does not yet re-project to 1e-9 px.

    Returns ``x, y, ok`` where ``ok`` marks pixels whose re-projection matches to
    1e-6 px (pixels outside the model's valid region are not ``ok``).
    """
    u = np.asarray(u, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    k = sensor.camera_matrix
    yd = (v - k[1, 2]) / k[1, 1]
    xd = (u - k[0, 2] - k[0, 1] * yd) / k[0, 0]
    if sensor.distortion_model is DistortionModel.NONE or sensor.distortion_coefficients.size == 0:
        return xd, yd, np.ones(np.shape(u), dtype=bool)
    x, y = xd.copy(), yd.copy()
    if sensor.distortion_model is not DistortionModel.EQUIDISTANT and u.size:
        import cv2

        pix = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-15)
        guess = cv2.undistortPoints(pix, k, sensor.distortion_coefficients, criteria=crit).reshape(
            -1, 2
        )
        x = guess[:, 0].reshape(u.shape).astype(np.float64)
        y = guess[:, 1].reshape(u.shape).astype(np.float64)
    uu, vv = normalised_to_pixels(sensor, x, y)
    todo = ~((np.abs(uu - u) < 1e-9) & (np.abs(vv - v) < 1e-9))
    if todo.any():
        x[todo], y[todo] = _gauss_newton(sensor, x[todo], y[todo], xd[todo], yd[todo], iterations)
        uu[todo], vv[todo] = normalised_to_pixels(sensor, x[todo], y[todo])
    ok = (np.abs(uu - u) < 1e-6) & (np.abs(vv - v) < 1e-6)
    return x, y, ok


def _gauss_newton(
    sensor: SensorSpec, x: F64, y: F64, xd: F64, yd: F64, iterations: int
) -> tuple[F64, F64]:
    """Solve distort(x, y) = (xd, yd) from a start (x, y) (1-D arrays)."""
    h = 1e-7
    for _ in range(iterations):
        fx, fy = distort(sensor, x, y)
        ex, ey = fx - xd, fy - yd
        ax, ay = distort(sensor, x + h, y)
        bx, by = distort(sensor, x, y + h)
        j11, j21 = (ax - fx) / h, (ay - fy) / h
        j12, j22 = (bx - fx) / h, (by - fy) / h
        det = j11 * j22 - j12 * j21
        with np.errstate(invalid="ignore", divide="ignore"):
            dx = (j22 * ex - j12 * ey) / det
            dy = (-j21 * ex + j11 * ey) / det
        step = np.hypot(dx, dy)
        # damp huge steps (far corners of strongly distorted models)
        scale = np.minimum(1.0, 0.5 / np.maximum(step, 1e-300))
        x = x - np.nan_to_num(dx * scale)
        y = y - np.nan_to_num(dy * scale)
        if float(np.nanmax(step, initial=0.0)) < 1e-14:
            break
    return x, y


@dataclass(frozen=True)
class RayGrid:
    """Per-pixel rays of a sensor, computed once and shared.

    ``x``, ``y``: (H, W) normalised coordinates of each pixel centre (the ray is
    ``(x, y, 1)`` in the sensor frame); ``valid``: (H, W) pixels with a ray;
    ``pixel_rad``: (H, W) angle subtended by one pixel (rad, mean of u and v);
    ``max_radius``: largest normalised radius of a valid pixel.
    """

    x: F64
    y: F64
    valid: npt.NDArray[np.bool_]
    pixel_rad: F64
    max_radius: float


def _compute_ray_grid(sensor: SensorSpec) -> RayGrid:
    h, w = sensor.height_px, sensor.width_px
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    x, y, ok = undistort_pixels(sensor, u, v)
    x = np.where(ok, x, 0.0)
    y = np.where(ok, y, 0.0)
    n = 1.0 / np.sqrt(x * x + y * y + 1.0)
    dirs = np.stack([x * n, y * n, n], axis=-1)
    du = np.zeros((h, w))
    dv = np.zeros((h, w))
    if w > 1:
        a = np.linalg.norm(np.diff(dirs, axis=1), axis=-1)
        du[:, :-1] += a
        du[:, 1:] += a
        du[:, 1:-1] /= 2
    if h > 1:
        b = np.linalg.norm(np.diff(dirs, axis=0), axis=-1)
        dv[:-1] += b
        dv[1:] += b
        dv[1:-1] /= 2
    pixel_rad = 0.5 * (du + dv) if (w > 1 and h > 1) else np.maximum(du, dv)
    radius = np.hypot(x, y)
    max_radius = float(radius[ok].max()) if ok.any() else 0.0
    return RayGrid(x=x, y=y, valid=ok, pixel_rad=pixel_rad, max_radius=max_radius)


_GRID_CACHE: dict[tuple[object, ...], RayGrid] = {}


def ray_grid(sensor: SensorSpec) -> RayGrid:
    """The (cached) per-pixel ray grid of a sensor."""
    key = sensor_key(sensor)
    grid = _GRID_CACHE.get(key)
    if grid is None:
        if len(_GRID_CACHE) > 64:
            _GRID_CACHE.clear()
        grid = _compute_ray_grid(sensor)
        _GRID_CACHE[key] = grid
    return grid


@lru_cache(maxsize=64)
def _unit(n: int) -> tuple[F64, F64]:
    a = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    return np.cos(a), np.sin(a)


def sphere_rim_points(centre_m: F64, radius_m: float, n: int = 32) -> F64:
    """Points of the sphere's occluding contour (tangent circle) seen from the origin.

    ``centre_m``: (3,) or (N, 3) centres; returns (n, 3) or (N, n, 3) points (same frame).
    """
    c = np.asarray(centre_m, dtype=np.float64)
    single = c.ndim == 1
    c = c.reshape(-1, 3)
    d = np.linalg.norm(c, axis=1, keepdims=True)
    axis = c / d
    helper = np.where(
        (np.abs(axis[:, 0]) < 0.9)[:, None], np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])
    )
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(axis, e1)
    rim_centre = c * (1 - radius_m**2 / d**2)
    rim_radius = radius_m * np.sqrt(np.maximum(d**2 - radius_m**2, 0.0)) / d
    cs, sn = _unit(n)
    pts = rim_centre[:, None, :] + rim_radius[:, :, None] * (
        cs[None, :, None] * e1[:, None, :] + sn[None, :, None] * e2[:, None, :]
    )
    out: F64 = pts[0] if single else pts
    return out
