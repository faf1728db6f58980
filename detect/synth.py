"""A small exact sphere renderer for tests, benchmarks and model training data.

Independent of ``capture`` (which ``detect`` may not import). Intensity frames use
supersampled ray–sphere coverage through the sensor's real distortion model (each
sub-pixel is undistorted to a ray and tested against the sphere's silhouette cone);
depth frames give the exact ray–sphere range at pixel centres, as z in millimetres.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.detect.geometry import pixels_to_rays, project_points
from ballcal.schemas.rig import Modality, SensorSpec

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


def _room_texture(h: int, w: int, rng: np.random.Generator, amplitude: float) -> F64:
    """(h, w) room-like background offsets: low-frequency blotches (two octaves), a wall
    corner (a vertical step) and a checkered floor below a random horizon."""
    import cv2

    out = np.zeros((h, w), dtype=np.float64)
    for cell in (int(rng.integers(40, 120)), int(rng.integers(10, 30))):
        small = rng.normal(0.0, 1.0, (h // cell + 3, w // cell + 3))
        big = cv2.resize(small, (w + 2 * cell, h + 2 * cell), interpolation=cv2.INTER_CUBIC)
        out += big[cell : cell + h, cell : cell + w] * amplitude * float(rng.uniform(0.2, 0.6))
    if rng.random() < 0.5:  # a wall corner
        x = int(rng.integers(0, w))
        side = slice(0, x) if rng.random() < 0.5 else slice(x, w)
        out[:, side] += rng.uniform(-1.0, 1.0) * amplitude
    if rng.random() < 0.5:  # a checkered floor
        y0 = int(rng.integers(h // 3, h))
        cell = int(rng.integers(12, 60))
        yy, xx = np.mgrid[y0:h, 0:w]
        depth = (yy - y0 + cell) / cell  # cells grow towards the bottom (perspective-like)
        sx = (xx - w / 2) / (cell * 0.25 * depth + 1e-9)
        checker = ((np.floor(sx) + np.floor(np.log1p(depth) * 4)) % 2) * 2 - 1
        out[y0:h] += checker * amplitude * float(rng.uniform(0.3, 1.0))
    return out


def _shade(
    sensor: SensorSpec,
    centre_m: F64,
    radius_m: float,
    bbox: tuple[int, int, int, int],
    light: F64,
    ambient: float,
    specular: float,
) -> tuple[F64, F64]:
    """Lambertian shading factor and specular highlight (grey levels) at the pixel
    centres of ``bbox``, from the sphere's surface normal (nearest surface point for
    rays that miss)."""
    x0, y0, x1, y1 = bbox
    gx, gy = np.meshgrid(np.arange(x0, x1, dtype=float), np.arange(y0, y1, dtype=float))
    rays = pixels_to_rays(sensor, np.stack([gx.ravel(), gy.ravel()], axis=1))
    c = np.asarray(centre_m, dtype=np.float64)
    b = rays @ c
    disc = np.maximum(b * b - (float(c @ c) - radius_m * radius_m), 0.0)
    t = b - np.sqrt(disc)
    n = (t[:, None] * rays - c[None, :]) / radius_m
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    lam = np.maximum(n @ light, 0.0)
    half = light[None, :] - rays
    half /= np.maximum(np.linalg.norm(half, axis=1, keepdims=True), 1e-12)
    spec = specular * 255.0 * np.maximum(np.sum(n * half, axis=1), 0.0) ** 30
    shape = (y1 - y0, x1 - x0)
    return (ambient + (1.0 - ambient) * lam).reshape(shape), spec.reshape(shape)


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
    light: Sequence[float] | F64 | None = None,
    ambient: float = 1.0,
    specular: float = 0.0,
    texture: float = 0.0,
    spheres: Sequence[tuple[F64, float, tuple[int, int, int]]] = (),
) -> npt.NDArray[Any]:
    """Render one frame of ``sensor`` with the ball at ``centre_m`` (sensor frame, metres).

    rgb → uint8 (H, W, 3); mono/ir → uint8 (H, W) (IR: a warm bright ball); depth → uint16
    (H, W) millimetres (z), background a fronto-parallel wall at ``background_m`` with
    ``clutter`` boxes in front. ``centre_m=None`` renders no ball. ``noise``: Gaussian
    intensity noise (grey levels); ``depth_noise_m``: depth noise standard deviation scaled
    by z² / (1 m)² (structured-light-like).

    Intensity frames only: ``light`` (3,) direction towards a light (sensor frame) shades
    the balls (Lambertian, ``ambient`` the unlit fraction, ``specular`` the highlight's
    peak as a fraction of 255; the default ``ambient=1`` is a flat disc); ``texture``
    adds a room-like background (blotches, a wall corner, a checkered floor) of that
    amplitude in grey levels; ``spheres``: other balls ``(centre_m, radius_m, rgb)``
    (drawn far to near with the ball).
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
    if texture > 0:
        img += _room_texture(h, w, rng, texture)[:, :, None]
    balls: list[tuple[F64, float, tuple[int, int, int]]] = list(spheres)
    if centre_m is not None:
        balls.append((np.asarray(centre_m, dtype=np.float64), radius_m, ball_rgb))
    balls.sort(key=lambda b: -float(np.linalg.norm(b[0])))
    lvec = None
    if light is not None:
        lvec = np.asarray(light, dtype=np.float64)
        lvec = lvec / max(float(np.linalg.norm(lvec)), 1e-12)
    for bc, br, brgb in balls:
        cov, (x0, y0, x1, y1) = coverage(sensor, bc, br, supersample)
        if not cov.size:
            continue
        if colour:
            ball = np.array(brgb, dtype=np.float64)
        elif sensor.modality is Modality.IR:
            ball = np.array([235.0])
        else:
            ball = np.array([0.299 * brgb[0] + 0.587 * brgb[1] + 0.114 * brgb[2]])
        value = np.broadcast_to(ball[None, None, :], (*cov.shape, nch))
        if lvec is not None and sensor.modality is not Modality.IR:
            lam, spec = _shade(sensor, bc, br, (x0, y0, x1, y1), lvec, ambient, specular)
            value = value * lam[:, :, None] + spec[:, :, None]
        sub = img[y0:y1, x0:x1]
        sub[:] = sub * (1.0 - cov[:, :, None]) + value * cov[:, :, None]
    if noise > 0:
        img += rng.normal(0.0, noise, img.shape)
    out = np.clip(np.round(img), 0, 255).astype(np.uint8)
    if not colour:
        return np.ascontiguousarray(out[:, :, 0])
    return out
