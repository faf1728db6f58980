"""A small exact sphere renderer for tests, benchmarks and model training data.

Independent of ``capture`` (which ``detect`` may not import). Intensity frames use
supersampled ray–sphere coverage through the sensor's real distortion model (each
sub-pixel is undistorted to a ray and tested against the sphere's silhouette cone);
depth frames give the exact ray–sphere range at pixel centres, as z in millimetres.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import numpy.typing as npt

from detect.geometry import pixels_to_rays, project_points
from schemas.rig import Modality, SensorSpec

F64 = npt.NDArray[np.float64]


def silhouette_points_px(sensor: SensorSpec, centre_m: F64, radius_m: float, n: int = 360) -> F64:
    """(n, 2) exact distorted pixel positions of the sphere's silhouette (cone rays projected)."""
    rays = silhouette_rays(centre_m, radius_m, n)
    return project_points(sensor, rays)


def silhouette_rays(centre_m: F64, radius_m: float, n: int = 64) -> F64:
    """(n, 3) exact unit rays tangent to the sphere (the silhouette cone), sensor frame."""
    c = np.asarray(centre_m, dtype=np.float64)
    d = float(np.linalg.norm(c))
    a = c / d
    alpha = math.asin(radius_m / d)
    u = np.cross(a, [0.0, 1.0, 0.0] if abs(a[1]) < 0.9 else [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(a, u)
    phi = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    out: F64 = math.cos(alpha) * a[None, :] + math.sin(alpha) * (
        np.cos(phi)[:, None] * u[None, :] + np.sin(phi)[:, None] * v[None, :]
    )
    return out


def ball_bbox_px(sensor: SensorSpec, centre_m: F64, radius_m: float) -> tuple[int, int, int, int]:
    """(x0, y0, x1, y1) integer pixel box (exclusive end) holding the silhouette, clipped."""
    pts = silhouette_points_px(sensor, centre_m, radius_m, 90)
    x0 = max(math.floor(pts[:, 0].min()) - 2, 0)
    y0 = max(math.floor(pts[:, 1].min()) - 2, 0)
    x1 = min(math.ceil(pts[:, 0].max()) + 3, sensor.width_px)
    y1 = min(math.ceil(pts[:, 1].max()) + 3, sensor.height_px)
    return x0, y0, max(x1, x0), max(y1, y0)


def coverage(
    sensor: SensorSpec, centre_m: F64, radius_m: float, supersample: int = 4
) -> tuple[F64, tuple[int, int, int, int]]:
    """Fraction of each pixel covered by the sphere inside its bbox: ((h, w) in [0, 1], bbox)."""
    x0, y0, x1, y1 = ball_bbox_px(sensor, centre_m, radius_m)
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 0)), (x0, y0, x1, y1)
    s = supersample
    offs = (np.arange(s) + 0.5) / s - 0.5
    xs = (np.arange(x0, x1)[:, None] + offs[None, :]).ravel()
    ys = (np.arange(y0, y1)[:, None] + offs[None, :]).ravel()
    gx, gy = np.meshgrid(xs, ys)
    rays = pixels_to_rays(sensor, np.stack([gx.ravel(), gy.ravel()], axis=1))
    c = np.asarray(centre_m, dtype=np.float64)
    d = float(np.linalg.norm(c))
    cos_alpha = math.sqrt(1.0 - (radius_m / d) ** 2)
    inside = (rays @ (c / d)) >= cos_alpha
    h, w = y1 - y0, x1 - x0
    cov = inside.reshape(h, s, w, s).mean(axis=(1, 3))
    return cov, (x0, y0, x1, y1)


def ray_sphere_depth_m(rays: F64, centre_m: F64, radius_m: float) -> F64:
    """(N,) range along each unit ray to the first sphere hit, metres (NaN on a miss)."""
    c = np.asarray(centre_m, dtype=np.float64)
    b = rays @ c
    disc = b * b - (float(c @ c) - radius_m * radius_m)
    t = b - np.sqrt(np.where(disc >= 0, disc, np.nan))
    return np.asarray(t, dtype=np.float64)


def _clutter(img: F64, rng: np.random.Generator, level: int, shape_value: Any) -> None:
    """Draw ``level`` random distractors (rectangles, rings, ellipses, lines) into ``img``."""
    import cv2

    h, w = img.shape[:2]
    for _ in range(level):
        kind = int(rng.integers(0, 4))
        col = shape_value(rng)
        cx, cy = int(rng.integers(0, w)), int(rng.integers(0, h))
        size = int(rng.integers(6, max(8, min(h, w) // 5)))
        if kind == 0:
            cv2.rectangle(img, (cx, cy), (cx + size, cy + size // 2 + 3), col, -1)
        elif kind == 1:
            cv2.circle(img, (cx, cy), size, col, int(rng.integers(1, 4)), cv2.LINE_AA)
        elif kind == 2:
            cv2.ellipse(
                img,
                (cx, cy),
                (size, size // 2 + 2),
                float(rng.uniform(0, 180)),
                0,
                360,
                col,
                int(rng.integers(1, 4)),
                cv2.LINE_AA,
            )
        else:
            cv2.line(
                img,
                (cx, cy),
                (int(rng.integers(0, w)), int(rng.integers(0, h))),
                col,
                int(rng.integers(1, 4)),
                cv2.LINE_AA,
            )


def render_frame(
    sensor: SensorSpec,
    centre_m: F64 | None,
    radius_m: float,
    *,
    rng: np.random.Generator,
    clutter: int = 0,
    noise: float = 2.0,
    ball_rgb: tuple[int, int, int] = (255, 110, 0),
    background_m: float = 6.0,
    depth_noise_m: float = 0.0,
    supersample: int = 4,
) -> npt.NDArray[Any]:
    """Render one frame of ``sensor`` with the ball at ``centre_m`` (sensor frame, metres).

    rgb → uint8 (H, W, 3); mono/ir → uint8 (H, W) (IR: a warm bright ball); depth → uint16
    (H, W) millimetres (z), background a fronto-parallel wall at ``background_m`` with
    ``clutter`` boxes in front. ``centre_m=None`` renders no ball. ``noise``: Gaussian
    intensity noise (grey levels); ``depth_noise_m``: depth noise standard deviation scaled
    by z² / (1 m)² (structured-light-like).
    """
    h, w = sensor.height_px, sensor.width_px
    if sensor.modality is Modality.DEPTH:
        z = np.full((h, w), background_m, dtype=np.float64)
        for _ in range(clutter):
            x0, y0 = int(rng.integers(0, w)), int(rng.integers(0, h))
            bw, bh = int(rng.integers(10, w // 4)), int(rng.integers(10, h // 4))
            z[y0 : y0 + bh, x0 : x0 + bw] = float(rng.uniform(1.0, background_m))
        if centre_m is not None:
            x0, y0, x1, y1 = ball_bbox_px(sensor, centre_m, radius_m)
            if x1 > x0 and y1 > y0:
                gx, gy = np.meshgrid(np.arange(x0, x1, dtype=float), np.arange(y0, y1, dtype=float))
                rays = pixels_to_rays(sensor, np.stack([gx.ravel(), gy.ravel()], axis=1))
                t = ray_sphere_depth_m(rays, centre_m, radius_m)
                zb = (t * rays[:, 2]).reshape(y1 - y0, x1 - x0)
                sub = z[y0:y1, x0:x1]
                hit = np.isfinite(zb) & (zb < sub)
                sub[hit] = zb[hit]
        if depth_noise_m > 0:
            z = z + rng.normal(0.0, 1.0, z.shape) * depth_noise_m * z * z
        return np.clip(np.round(z * 1000.0), 0, 65535).astype(np.uint16)
    colour = sensor.modality is Modality.RGB
    nch = 3 if colour else 1
    base = rng.uniform(40, 140, size=nch)
    img = np.empty((h, w, nch), dtype=np.float64)
    img[:] = base
    # a smooth illumination gradient
    gy = np.linspace(-1.0, 1.0, h)[:, None, None]
    img += 20.0 * gy

    def shape_value(r: np.random.Generator) -> Any:
        vals = r.uniform(0, 255, size=nch)
        return tuple(float(v) for v in vals) if colour else float(vals[0])

    if clutter:
        img2 = np.ascontiguousarray(img[:, :, 0] if not colour else img)
        _clutter(img2, rng, clutter, shape_value)
        img = img2.reshape(h, w, nch)
    if centre_m is not None:
        cov, (x0, y0, x1, y1) = coverage(sensor, centre_m, radius_m, supersample)
        if cov.size:
            if colour:
                ball = np.array(ball_rgb, dtype=np.float64)
            elif sensor.modality is Modality.IR:
                ball = np.array([235.0])
            else:
                ball = np.array([0.299 * ball_rgb[0] + 0.587 * ball_rgb[1] + 0.114 * ball_rgb[2]])
            sub = img[y0:y1, x0:x1]
            sub[:] = sub * (1.0 - cov[:, :, None]) + ball[None, None, :] * cov[:, :, None]
    if noise > 0:
        img += rng.normal(0.0, noise, img.shape)
    out = np.clip(np.round(img), 0, 255).astype(np.uint8)
    if not colour:
        return np.ascontiguousarray(out[:, :, 0])
    return out
