"""Per-frame rendering of the ball into a sensor's image.

The ball is ray-traced exactly: every pixel's ray (through the sensor's
distortion model, see :mod:`capture.camera`) is intersected with the sphere, so
off-axis balls project as ellipses and distorted ones as the right ovals. Edges
are anti-aliased from the angular distance of each pixel's ray to the sphere's
silhouette cone (the pixel's covered fraction is a linear ramp one pixel wide,
centred on the exact edge), which keeps area and centroid unbiased to well
under 0.1 px. Only the pixels inside the ball's bounding box are traced; the
static background comes from :class:`capture.scene.Scene`, traced once per sensor.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from ballcal.capture.camera import RayGrid, ray_grid, sensor_from_ref_matrix, sensor_key
from ballcal.capture.errors import CaptureError
from ballcal.capture.props import CapsuleLayer, Holder, capsule_layer
from ballcal.capture.scene import Background, Scene
from ballcal.schemas.rig import Modality, SensorSpec

F64 = npt.NDArray[np.float64]

DEFAULT_BALL_RGB = (255, 110, 0)
MONO_RESPONSE = np.array([0.70, 0.25, 0.05])
"""Mono camera response to linear R, G, B (a red/NIR-leaning silicon sensor: the
orange ball shows brighter than the cool walls)."""
_COARSE_STEP = 8


@dataclass(frozen=True)
class BallLayer:
    """The ball in one sensor's image, inside the patch rows ``y0:y0+h``, cols ``x0:x0+w``.

    ``coverage``: (h, w) fraction of each pixel covered by the ball (occlusion by
    the scene ignored); ``z_m``: (h, w) depth along the optical axis of the ball's
    surface on each pixel's ray (the closest approach where the ray misses);
    ``normal``: (h, w, 3) unit surface normal, sensor frame; ``cos_view``: (h, w)
    cosine between the normal and the direction back to the camera.
    """

    x0: int
    y0: int
    coverage: F64
    z_m: F64
    normal: F64
    cos_view: F64

    @property
    def shape(self) -> tuple[int, int]:
        """(h, w) of the patch."""
        return (int(self.coverage.shape[0]), int(self.coverage.shape[1]))


@dataclass(frozen=True)
class _Coarse:
    rays: F64  # (N, 3) unit rays
    u: npt.NDArray[np.int64]
    v: npt.NDArray[np.int64]
    step: int
    g_max: float


_COARSE_CACHE: dict[tuple[object, ...], _Coarse] = {}


def _coarse(sensor: SensorSpec, grid: RayGrid) -> _Coarse:
    key = sensor_key(sensor)
    c = _COARSE_CACHE.get(key)
    if c is None:
        h, w = grid.x.shape
        us = np.unique(np.append(np.arange(0, w, _COARSE_STEP), w - 1))
        vs = np.unique(np.append(np.arange(0, h, _COARSE_STEP), h - 1))
        vv, uu = np.meshgrid(vs, us, indexing="ij")
        keep = grid.valid[vv, uu]
        x, y = grid.x[vv, uu][keep], grid.y[vv, uu][keep]
        n = 1.0 / np.sqrt(x * x + y * y + 1)
        c = _Coarse(
            rays=np.stack([x * n, y * n, n], axis=1),
            u=uu[keep].astype(np.int64),
            v=vv[keep].astype(np.int64),
            step=_COARSE_STEP,
            g_max=float(grid.pixel_rad.max()),
        )
        if len(_COARSE_CACHE) > 64:
            _COARSE_CACHE.clear()
        _COARSE_CACHE[key] = c
    return c


def ball_bbox(
    sensor: SensorSpec, centre_sensor_m: F64, radius_m: float
) -> tuple[int, int, int, int] | None:
    """Pixel box ``(x0, y0, x1, y1)`` (exclusive ends) holding every pixel the ball
    touches, with a 2 px margin; ``None`` if the ball is not in the image."""
    c = np.asarray(centre_sensor_m, dtype=np.float64)
    dist = float(np.linalg.norm(c))
    if dist <= radius_m * 1.0001:
        return None
    grid = ray_grid(sensor)
    co = _coarse(sensor, grid)
    alpha = float(np.arcsin(radius_m / dist))
    chat = c / dist
    cosang = np.clip(co.rays @ chat, -1.0, 1.0)
    # any pixel inside the cone lies within step/sqrt(2) px of a coarse sample
    near = np.arccos(cosang) - alpha < co.step * co.g_max
    if not near.any():
        return None
    h, w = grid.x.shape
    m = co.step + 2
    x0 = max(int(co.u[near].min()) - m, 0)
    x1 = min(int(co.u[near].max()) + m + 1, w)
    y0 = max(int(co.v[near].min()) - m, 0)
    y1 = min(int(co.v[near].max()) + m + 1, h)
    return (x0, y0, x1, y1)


def ball_layer(
    sensor: SensorSpec,
    centre_sensor_m: Sequence[float] | F64,
    radius_m: float,
    *,
    bbox: tuple[int, int, int, int] | None = None,
) -> BallLayer | None:
    """Ray-trace the ball (centre (3,) in metres, sensor frame) into the sensor's pixels.

    ``None`` when no pixel sees the ball. ``bbox`` forces the patch (x0, y0, x1, y1).
    """
    c = np.asarray(centre_sensor_m, dtype=np.float64).reshape(3)
    if not np.all(np.isfinite(c)) or radius_m <= 0:
        raise CaptureError(
            f"sensor {sensor.name}: ball centre {c.tolist()} / radius {radius_m}: "
            "expected a finite centre and a positive radius"
        )
    box = bbox if bbox is not None else ball_bbox(sensor, c, radius_m)
    if box is None:
        return None
    x0, y0, x1, y1 = box
    grid = ray_grid(sensor)
    x = grid.x[y0:y1, x0:x1]
    y = grid.y[y0:y1, x0:x1]
    valid = grid.valid[y0:y1, x0:x1]
    dist = float(np.linalg.norm(c))
    if dist <= radius_m:
        return None
    inv = 1.0 / np.sqrt(x * x + y * y + 1.0)
    dx, dy, dz = x * inv, y * inv, inv
    chat = c / dist
    cos_t = dx * chat[0] + dy * chat[1] + dz * chat[2]
    cx = dy * chat[2] - dz * chat[1]
    cy = dz * chat[0] - dx * chat[2]
    cz = dx * chat[1] - dy * chat[0]
    theta = np.arctan2(np.sqrt(cx * cx + cy * cy + cz * cz), cos_t)
    f = theta - np.arcsin(radius_m / dist)  # rad outside the silhouette cone (<0 inside)
    if theta.shape[0] >= 2 and theta.shape[1] >= 2:
        gy, gx = np.gradient(theta)
        g = np.hypot(gx, gy)
        g = np.where(g > 1e-12, g, grid.pixel_rad[y0:y1, x0:x1])
    else:
        g = grid.pixel_rad[y0:y1, x0:x1]
    coverage = np.clip(0.5 - f / g, 0.0, 1.0)
    coverage[~valid] = 0.0
    # ray (x, y, 1) * t: t is the depth along the optical axis
    a = x * x + y * y + 1.0
    b = x * c[0] + y * c[1] + c[2]
    disc = np.maximum(b * b - a * (dist * dist - radius_m * radius_m), 0.0)
    t = (b - np.sqrt(disc)) / a
    p = np.stack([x * t, y * t, t], axis=-1)
    normal = (p - c) / radius_m
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    view = -p / np.linalg.norm(p, axis=-1, keepdims=True)
    cos_view = np.clip(np.einsum("ijk,ijk->ij", normal, view), 0.0, 1.0)
    return BallLayer(x0=x0, y0=y0, coverage=coverage, z_m=t, normal=normal, cos_view=cos_view)


# --------------------------------------------------------------------------- images

_DEFAULT_SCENES: dict[str, Scene] = {}


def _default_scene(clutter: str) -> Scene:
    scene = _DEFAULT_SCENES.get(clutter)
    if scene is None:
        scene = Scene.default(clutter=clutter)
        _DEFAULT_SCENES[clutter] = scene
    return scene


@dataclass(frozen=True)
class SensorLook:
    """How a sensor renders: image noise (std, in grey levels or metres) and blur."""

    noise_std: float
    blur_sigma_px: float


LOOKS = {
    Modality.RGB: SensorLook(noise_std=2.0, blur_sigma_px=0.0),
    Modality.MONO: SensorLook(noise_std=2.0, blur_sigma_px=0.0),
    Modality.IR: SensorLook(noise_std=3.5, blur_sigma_px=0.8),
    Modality.DEPTH: SensorLook(noise_std=1.0, blur_sigma_px=0.0),
}


def depth_noise_std_m(z_m: F64 | npt.NDArray[np.float32]) -> F64:
    """Depth noise (1 sigma, metres) at depth ``z_m``: a Kinect-like quadratic model
    (Nguyen et al. 2012): 1.2 mm + 1.9 mm/m^2 (z - 0.4 m)^2."""
    z = np.asarray(z_m, dtype=np.float64)
    return 0.0012 + 0.0019 * (z - 0.4) ** 2


def _noise_bank(bg: Background, shape: tuple[int, ...], seed: int) -> npt.NDArray[np.float32]:
    key = f"noise{shape}"
    bank = bg.cache.get(key)
    if bank is None:
        rng = np.random.default_rng([seed, 99])
        pad = (shape[0] + 37, shape[1] + 41, *shape[2:])
        bank = rng.standard_normal(pad).astype(np.float32)
        bg.cache[key] = bank
    return np.asarray(bank, dtype=np.float32)


def _noise(
    bg: Background, shape: tuple[int, ...], rng: np.random.Generator
) -> npt.NDArray[np.float32]:
    bank = _noise_bank(bg, shape, 0)
    oy = int(rng.integers(0, bank.shape[0] - shape[0] + 1))
    ox = int(rng.integers(0, bank.shape[1] - shape[1] + 1))
    out = bank[oy : oy + shape[0], ox : ox + shape[1]]
    if rng.integers(2):
        out = out[::-1]
    return out


def _shaded_ball(layer: BallLayer, albedo: F64, light_sensor: F64, ambient: float = 0.35) -> F64:
    lam = np.clip(layer.normal @ light_sensor, 0.0, 1.0)
    half = light_sensor + np.array([0.0, 0.0, -1.0])
    half = half / max(float(np.linalg.norm(half)), 1e-9)
    spec = np.clip(layer.normal @ half, 0.0, 1.0) ** 40 * 0.25
    shade = ambient + (1 - ambient) * lam
    out: F64 = np.clip(albedo[None, None, :] * shade[..., None] + spec[..., None], 0.0, 1.0)
    return out


def _base_image(sensor: SensorSpec, bg: Background) -> npt.NDArray[np.float32]:
    """The background in the sensor's modality, float32 in [0, 1] (cached)."""
    if sensor.modality is Modality.RGB:
        return bg.colour
    key = f"base_{sensor.modality.value}"
    base = bg.cache.get(key)
    if base is None:
        if sensor.modality is Modality.MONO:
            base = bg.colour @ MONO_RESPONSE.astype(np.float32)
        else:  # IR: its own contrast (cool room, warm ball)
            base = 0.15 + 0.6 * bg.ir
        bg.cache[key] = base
    return np.asarray(base, dtype=np.float32)


def render_frame(
    sensor: SensorSpec,
    centre_sensor_m: Sequence[float] | F64,
    radius_m: float,
    *,
    rng: np.random.Generator,
    scene: Scene | None = None,
    clutter: str = "moderate",
    colour_rgb: Sequence[int] | None = None,
    noise: bool = True,
    visible: bool = True,
    blur_path_sensor_m: Sequence[Sequence[float]] | F64 | None = None,
    gain: float = 1.0,
    depth_scale: float = 1.0,
    holder: Holder | None = None,
    depth_bleed_px: int = 0,
) -> npt.NDArray[Any]:
    """The image ``sensor`` would see of a ball at ``centre_sensor_m`` (3,) metres,
    sensor frame, radius ``radius_m``.

    Returns RGB uint8 (H, W, 3) for ``rgb``, uint8 (H, W) for ``mono``/``ir``,
    uint16 (H, W) millimetres for ``depth`` (0 = invalid: out of range, holes at
    silhouette edges and grazing angles, random dropouts). ``scene``: the room
    (default: :meth:`Scene.default` with ``clutter``); ``noise``: sensor noise,
    blur and depth dropouts (off gives the exact rendering); ``visible``: False
    renders the background only; ``blur_path_sensor_m``: (K, 3) ball centres
    over the exposure, averaged for motion blur (replaces ``centre_sensor_m``);
    ``gain``: global lighting factor. ``depth_scale`` (depth only): the values
    written are the true depths x this factor (noise included; a sensor reading
    ``depth_scale`` - 1 long), before the working-range cut-off. ``gain`` above 1
    overexposes: channels clip at 255 (an orange ball turns yellow-white), after the lens
    blur and the noise, as on a sensor. ``holder``:
    a stick or a hand attached to the ball (:class:`capture.props.Holder`, its direction
    in the sensor frame), rendered in every modality, also when ``visible`` is False (a
    holder without its ball). ``depth_bleed_px`` (depth only): structured-light edge
    bleeding: pixels up to this many px beyond a depth edge take the nearer surface's
    depth (a min filter over a disc, applied where it is nearer by > max(0.1 m, 5 %)).
    """
    if not sensor.modality.is_camera:
        raise CaptureError(
            f"sensor {sensor.name}: modality {sensor.modality.value} is not rendered"
        )
    scn = scene if scene is not None else _default_scene(clutter)
    bg = scn.background(sensor)
    albedo = np.asarray(colour_rgb if colour_rgb is not None else DEFAULT_BALL_RGB, float) / 255.0
    look = LOOKS[sensor.modality]
    centres = (
        np.asarray(blur_path_sensor_m, dtype=np.float64).reshape(-1, 3)
        if blur_path_sensor_m is not None
        else np.asarray(centre_sensor_m, dtype=np.float64).reshape(1, 3)
    )
    layers: list[BallLayer] = []
    if visible:
        boxes = [b for b in (ball_bbox(sensor, cc, radius_m) for cc in centres) if b is not None]
        if boxes:
            box = (
                min(b[0] for b in boxes),
                min(b[1] for b in boxes),
                max(b[2] for b in boxes),
                max(b[3] for b in boxes),
            )
            for cc in centres:
                lay = ball_layer(sensor, cc, radius_m, bbox=box)
                if lay is not None:
                    layers.append(lay)
    light = sensor_from_ref_matrix(sensor)[:3, :3] @ scn.light_dir_ref
    caps: list[CapsuleLayer] = []
    if holder is not None and holder.kind != "none":
        mid = centres[len(centres) // 2]
        caps = [
            cl
            for cl in (capsule_layer(sensor, cap) for cap in holder.capsules(mid, radius_m))
            if cl is not None
        ]
    if sensor.modality is Modality.DEPTH:
        return _render_depth(sensor, bg, layers, rng, noise, depth_scale, caps, depth_bleed_px)
    import cv2

    base = _base_image(sensor, bg)
    # gain above 1 can push the exposed scene past the sensor's clip level: the image is
    # then formed in the sensor's order (exposure, lens blur, noise, then clipping and
    # quantisation, :func:`_expose_clipped`); at gain <= 1 no radiance reaches the clip
    # (they are <= 1), so quantising first differs from that order by rounding only
    clipping = gain > 1.0
    # the float copy is not yet clipped
    img: npt.NDArray[Any] = (
        base * np.float32(255.0 * gain) if clipping else _base_u8(sensor, bg, base).copy()
    )
    if caps:
        _composite_props(sensor, img, base, bg, layers, caps, albedo, light, gain)
    elif layers:
        lay0 = layers[0]
        h, w = lay0.shape
        sl = (slice(lay0.y0, lay0.y0 + h), slice(lay0.x0, lay0.x0 + w))
        z_bg = bg.z_m[sl]
        cov_sum = np.zeros((h, w))
        col_sum = np.zeros((h, w, 3)) if base.ndim == 3 else np.zeros((h, w))
        for lay in layers:
            cov = np.where(lay.z_m < z_bg, lay.coverage, 0.0)
            col: F64
            if sensor.modality is Modality.IR:
                col = 0.86 * (0.8 + 0.2 * lay.cos_view)
            else:
                shaded = _shaded_ball(lay, albedo, light)
                col = shaded @ MONO_RESPONSE if sensor.modality is Modality.MONO else shaded
            cov_sum += cov
            col_sum += (cov[..., None] * col) if base.ndim == 3 else cov * col
        n = float(len(layers))
        cov_m = cov_sum / n
        col_m = col_sum / n
        patch = base[sl].astype(np.float64)
        if base.ndim == 3:
            mixed = patch * (1 - cov_m[..., None]) + col_m
        else:
            mixed = patch * (1 - cov_m) + col_m
        if clipping:
            img[sl] = mixed * (255.0 * gain)
        else:
            img[sl] = np.clip(mixed * (255.0 * gain) + 0.5, 0, 255).astype(np.uint8)
    if clipping:
        return _expose_clipped(bg, img, look, rng, noise)
    if noise and look.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), look.blur_sigma_px)
    if noise and look.noise_std > 0:
        img = cv2.add(img, _int_noise(bg, img.shape, look.noise_std, rng), dtype=cv2.CV_8U)
    result: npt.NDArray[np.uint8] = np.asarray(img, dtype=np.uint8)
    return result


def _expose_clipped(
    bg: Background,
    irradiance: npt.NDArray[np.float32],
    look: SensorLook,
    rng: np.random.Generator,
    noise: bool,
) -> npt.NDArray[np.uint8]:
    """An overexposed frame as a sensor forms it: ``irradiance`` (H, W[, 3]) float32 in
    grey levels, unclipped (the exposed scene, anti-aliased by pixel coverage), blurred by
    the lens (``look.blur_sigma_px``), the sensor noise added, then clipped at 255 and
    rounded: a clipped pixel reads 255 whatever the noise, and a ball brighter than the
    clip level keeps, outside the clipped disc, the lower part of its blurred edge (its
    width and shape carry how far above the clip the ball was). The same noise draws as
    the unclipped path (:func:`_int_noise`). Blooming (charge spilling into neighbouring
    pixels, CCDs without anti-blooming drains) is not modelled."""
    import cv2

    img: npt.NDArray[Any] = irradiance
    if noise and look.blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), look.blur_sigma_px)
    if noise and look.noise_std > 0:
        img = img + _int_noise(bg, img.shape, look.noise_std, rng)
    out: npt.NDArray[np.uint8] = np.clip(img + 0.5, 0, 255).astype(np.uint8)
    return out


def _base_u8(
    sensor: SensorSpec, bg: Background, base: npt.NDArray[np.float32]
) -> npt.NDArray[np.uint8]:
    key = f"u8_{sensor.modality.value}"
    out = bg.cache.get(key)
    if out is None:
        out = np.clip(base * 255.0 + 0.5, 0, 255).astype(np.uint8)
        bg.cache[key] = out
    return np.asarray(out, dtype=np.uint8)


def _int_noise(
    bg: Background, shape: tuple[int, ...], std: float, rng: np.random.Generator
) -> npt.NDArray[np.int16]:
    """A crop of a cached bank of rounded Gaussian noise (grey levels), int16."""
    key = f"inoise{shape}{std}"
    bank = bg.cache.get(key)
    if bank is None:
        unit = _noise_bank(bg, shape, 0)
        bank = np.round(unit * std).astype(np.int16)
        bg.cache[key] = bank
    oy = int(rng.integers(0, bank.shape[0] - shape[0] + 1))
    ox = int(rng.integers(0, bank.shape[1] - shape[1] + 1))
    return np.asarray(bank[oy : oy + shape[0], ox : ox + shape[1]], dtype=np.int16)


def _render_depth(
    sensor: SensorSpec,
    bg: Background,
    layers: list[BallLayer],
    rng: np.random.Generator,
    noise: bool,
    depth_scale: float = 1.0,
    caps: Sequence[CapsuleLayer] = (),
    bleed_px: int = 0,
) -> npt.NDArray[np.uint16]:
    lo, hi = sensor.working_range_m
    z_bg = bg.cache.get("depth_z")
    if z_bg is None:
        zz = bg.z_m.astype(np.float32)
        zz[~np.isfinite(zz)] = 0.0
        z_bg = zz
        bg.cache["depth_z"] = z_bg
        bg.cache["depth_sigma"] = depth_noise_std_m(z_bg).astype(np.float32)
    z = np.array(z_bg, dtype=np.float32, copy=True)
    if noise:
        z += _noise(bg, z.shape, rng) * bg.cache["depth_sigma"]
    sl: tuple[slice, slice] | None = None
    if layers:
        lay = layers[len(layers) // 2]
        h, w = lay.shape
        sl = (slice(lay.y0, lay.y0 + h), slice(lay.x0, lay.x0 + w))
        cov = np.mean([la.coverage for la in layers], axis=0) if len(layers) > 1 else lay.coverage
        zb = lay.z_m
        behind = bg.z_m[sl]
        in_front = zb < behind
        on = (cov >= 0.5) & in_front
        zb_n = zb + _noise(bg, (h, w), rng) * depth_noise_std_m(zb) if noise else zb
        z[sl] = np.where(on, zb_n, z[sl])
        if noise:
            edge = (cov > 0.0) & (cov < 1.0) & in_front
            grazing = on & (lay.cos_view < 0.3)
            u = rng.random((h, w))
            patch = z[sl]
            patch[(edge & (u < 0.6)) | (grazing & (u < 0.5))] = 0.0
    if caps:
        _depth_props(bg, z, layers, caps, rng, noise)
    if bleed_px > 0:
        z = _bleed_depth(z, bleed_px)
    if noise:
        z[_noise(bg, z.shape, rng) > 2.878] = 0.0  # 0.2 % random dropouts (N(0,1) tail)
    if depth_scale != 1.0:
        z *= np.float32(depth_scale)  # what the sensor reads: the whole cloud scaled
    z[(z < lo) | (z > hi)] = 0.0
    out: npt.NDArray[np.uint16] = (z * 1000.0 + 0.5).astype(np.uint16)
    return out


def _shade_matte(normal: F64, albedo: F64, light_sensor: F64, ambient: float = 0.35) -> F64:
    lam = np.clip(normal @ light_sensor, 0.0, 1.0)
    out: F64 = albedo[None, None, :] * (ambient + (1 - ambient) * lam)[..., None]
    return out


def _composite_props(
    sensor: SensorSpec,
    img: npt.NDArray[Any],
    base: npt.NDArray[np.float32],
    bg: Background,
    layers: list[BallLayer],
    caps: list[CapsuleLayer],
    albedo: F64,
    light: F64,
    gain: float,
) -> None:
    """Composite the ball (motion-blur layers averaged) and the holder's capsules over
    the background in ``img`` (in place), per pixel in depth order, back to front."""
    boxes = [(c.x0, c.y0, c.x0 + c.coverage.shape[1], c.y0 + c.coverage.shape[0]) for c in caps]
    if layers:
        lh, lw = layers[0].shape
        boxes.append((layers[0].x0, layers[0].y0, layers[0].x0 + lw, layers[0].y0 + lh))
    x0, y0 = min(b[0] for b in boxes), min(b[1] for b in boxes)
    x1, y1 = max(b[2] for b in boxes), max(b[3] for b in boxes)
    h, w = y1 - y0, x1 - x0
    z_bg = bg.z_m[y0:y1, x0:x1].astype(np.float64)
    colour = base.ndim == 3
    nch = 3 if colour else 1

    def value(normal: F64, cos_view: F64, alb: F64, ir: float, ball: bool) -> F64:
        if sensor.modality is Modality.IR:
            flat: F64 = (ir * (0.8 + 0.2 * cos_view))[..., None]
            return flat
        shaded = (
            _shaded_ball_normals(normal, alb, light) if ball else _shade_matte(normal, alb, light)
        )
        if sensor.modality is Modality.MONO:
            grey: F64 = (shaded @ MONO_RESPONSE)[..., None]
            return grey
        return shaded

    alphas, premult, depths = [], [], []
    if layers:
        lay0 = layers[0]
        lh, lw = lay0.shape
        a = np.zeros((h, w))
        col = np.zeros((h, w, nch))
        sl = (slice(lay0.y0 - y0, lay0.y0 - y0 + lh), slice(lay0.x0 - x0, lay0.x0 - x0 + lw))
        for lay in layers:
            cov = np.where(lay.z_m < z_bg[sl], lay.coverage, 0.0)
            a[sl] += cov / len(layers)
            col[sl] += (
                cov[..., None] * value(lay.normal, lay.cos_view, albedo, 0.86, True) / len(layers)
            )
        zz = np.full((h, w), np.inf)
        zz[sl] = lay0.z_m
        alphas.append(a)
        premult.append(col)
        depths.append(zz)
    for cl in caps:
        ch, cw = cl.coverage.shape
        sl = (slice(cl.y0 - y0, cl.y0 - y0 + ch), slice(cl.x0 - x0, cl.x0 - x0 + cw))
        a = np.zeros((h, w))
        col = np.zeros((h, w, nch))
        cov = np.where(cl.z_m < z_bg[sl], cl.coverage, 0.0)
        a[sl] = cov
        alb = np.asarray(cl.capsule.colour, dtype=np.float64)
        col[sl] = cov[..., None] * value(cl.normal, cl.cos_view, alb, cl.capsule.ir, False)
        zz = np.full((h, w), np.inf)
        zz[sl] = np.where(cov > 0, cl.z_m, np.inf)
        alphas.append(a)
        premult.append(col)
        depths.append(zz)
    out = base[y0:y1, x0:x1].astype(np.float64).reshape(h, w, nch)
    z_stack = np.stack(depths)
    order = np.argsort(-z_stack, axis=0, kind="stable")  # farthest first
    a_stack = np.stack(alphas)
    c_stack = np.stack(premult)
    for k in range(order.shape[0]):
        idx = order[k]
        a = np.take_along_axis(a_stack, idx[None], axis=0)[0]
        col = np.take_along_axis(c_stack, idx[None, ..., None], axis=0)[0]
        out = out * (1.0 - a[..., None]) + col
    res = out * (255.0 * gain)
    if img.dtype == np.uint8:
        res = np.clip(res + 0.5, 0, 255).astype(np.uint8)
    img[y0:y1, x0:x1] = res if colour else res[..., 0]


def _shaded_ball_normals(normal: F64, albedo: F64, light_sensor: F64) -> F64:
    """:func:`_shaded_ball` on an array of normals (h, w, 3)."""
    lam = np.clip(normal @ light_sensor, 0.0, 1.0)
    half = light_sensor + np.array([0.0, 0.0, -1.0])
    half = half / max(float(np.linalg.norm(half)), 1e-9)
    spec = np.clip(normal @ half, 0.0, 1.0) ** 40 * 0.25
    shade = 0.35 + 0.65 * lam
    out: F64 = np.clip(albedo[None, None, :] * shade[..., None] + spec[..., None], 0.0, 1.0)
    return out


def _depth_props(
    bg: Background,
    z: npt.NDArray[np.float32],
    layers: list[BallLayer],
    caps: Sequence[CapsuleLayer],
    rng: np.random.Generator,
    noise: bool,
) -> None:
    """Write the holder's capsules into the depth image ``z`` (metres, in place) where
    they are nearer than the background and the ball."""
    near = bg.z_m.astype(np.float64)  # a copy
    if layers:
        lay = layers[len(layers) // 2]
        lh, lw = lay.shape
        sl = (slice(lay.y0, lay.y0 + lh), slice(lay.x0, lay.x0 + lw))
        near[sl] = np.where(lay.coverage >= 0.5, np.minimum(lay.z_m, near[sl]), near[sl])
    for cl in caps:
        ch, cw = cl.coverage.shape
        sl = (slice(cl.y0, cl.y0 + ch), slice(cl.x0, cl.x0 + cw))
        front = cl.z_m < near[sl]
        on = (cl.coverage >= 0.5) & front
        zc = cl.z_m + _noise(bg, (ch, cw), rng) * depth_noise_std_m(cl.z_m) if noise else cl.z_m
        patch = z[sl]
        patch[on] = zc[on]
        if noise:
            edge = (cl.coverage > 0.0) & (cl.coverage < 1.0) & front
            patch[edge & (rng.random((ch, cw)) < 0.6)] = 0.0
        near[sl] = np.where(on, np.minimum(cl.z_m, near[sl]), near[sl])


def _bleed_depth(z: npt.NDArray[np.float32], bleed_px: int) -> npt.NDArray[np.float32]:
    """Structured-light edge bleeding: each pixel within ``bleed_px`` of a nearer surface
    (by more than max(0.1 m, 5 %)) takes that surface's depth (the nearest within the
    disc); holes next to it are filled the same way."""
    import cv2

    zz = np.where(z > 0, z, np.inf).astype(np.float32)
    k = 2 * int(bleed_px) + 1
    zmin = cv2.erode(zz, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (k, k)))
    jump = np.isfinite(zmin) & (zmin < zz - np.maximum(0.1, 0.05 * zmin))
    out: npt.NDArray[np.float32] = np.where(jump, zmin, z).astype(np.float32)
    return out
