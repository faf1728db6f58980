"""The shading fit (detect.shading) against independently rendered Lambertian spheres."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pytest

from ballcal.detect.shading import fit_shaded_disc

F32 = npt.NDArray[np.float32]


def render_sphere(
    shape: tuple[int, int],
    centre: tuple[float, float],
    r: float,
    light: tuple[float, float, float],
    ambient: float,
    diffuse: float,
    background: F32,
    *,
    blur_px: float = 1.0,
    noise: float = 2.0,
    seed: int = 0,
) -> F32:
    """A matte sphere's image: 8×8 supersampled coverage and shading (true normals,
    max(0, n·L)), over ``background``, Gaussian-blurred (OpenCV) and with noise."""
    import cv2

    ss = 8
    h, w = shape
    ys, xs = np.mgrid[0 : h * ss, 0 : w * ss]
    x = (xs + 0.5) / ss - 0.5
    y = (ys + 0.5) / ss - 0.5
    dx, dy = (x - centre[0]) / r, (y - centre[1]) / r
    rho2 = dx * dx + dy * dy
    inside = rho2 < 1.0
    nz = -np.sqrt(np.clip(1.0 - rho2, 0.0, 1.0))
    lam = np.clip(dx * light[0] + dy * light[1] + nz * light[2], 0.0, None)
    bg = np.repeat(np.repeat(background, ss, axis=0), ss, axis=1)
    fine = np.where(inside, ambient + diffuse * lam, bg)
    img = fine.reshape(h, ss, w, ss).mean(axis=(1, 3)).astype(np.float32)
    img = cv2.GaussianBlur(img, (0, 0), blur_px)
    rng = np.random.default_rng(seed)
    out: F32 = (img + rng.normal(0.0, noise, img.shape)).astype(np.float32)
    return out


def _unit(v: tuple[float, float, float]) -> tuple[float, float, float]:
    n = math.sqrt(sum(c * c for c in v))
    return (v[0] / n, v[1] / n, v[2] / n)


@pytest.mark.parametrize("seed", range(4))
def test_circle_of_a_sphere_whose_dark_side_is_the_background(seed: int) -> None:
    """A 13 px sphere lit from above-right, ambient 70 grey levels, in front of a wall
    (150) above a floor of its dark side's grey (70) whose line crosses it: below the
    line the rim is not in the image. The shading fit, started from a guess 2 px off
    and 20 % small, finds the radius within 0.3 px, the centre within 0.45 px (it is
    ~0.3 px towards the lit side: the model blurs the disc's edge, not the shading's
    steep rise just inside the lit rim) and the light within 10°."""
    rng = np.random.default_rng(100 + seed)
    cx, cy, r = 40.0 + rng.uniform(-0.5, 0.5), 40.0 + rng.uniform(-0.5, 0.5), 13.0
    light = _unit((0.3, -0.75, -0.6))
    bg = np.full((80, 80), 150.0, dtype=np.float32)
    bg[int(cy) + 2 :, :] = 70.0
    img = render_sphere((80, 80), (cx, cy), r, light, 70.0, 145.0, bg, seed=seed)
    fit = fit_shaded_disc(img, cx + 1.5, cy - 1.3, 0.8 * r)
    assert fit is not None
    assert math.hypot(fit.cx - cx, fit.cy - cy) < 0.45
    assert abs(fit.r - r) < 0.3
    cos_l = float(np.dot(fit.light, light))
    assert math.degrees(math.acos(min(cos_l, 1.0))) < 10.0
    assert abs(fit.ambient - 70.0) < 8.0 and abs(fit.diffuse - 145.0) < 15.0
    assert fit.residual_mad < 2.0 * fit.noise_mad + 1.0


def test_a_flat_disc_has_no_shading() -> None:
    """A uniformly bright disc (a sticker, a lamp) is fitted with a diffuse gain near 0:
    the detector's strong-shading condition rejects it."""
    bg = np.full((80, 80), 60.0, dtype=np.float32)
    img = render_sphere((80, 80), (40.0, 40.0), 14.0, (0.0, 0.0, -1.0), 160.0, 0.0, bg)
    fit = fit_shaded_disc(img, 40.5, 39.0, 12.0)
    assert fit is not None
    assert abs(fit.diffuse) < 0.2 * fit.ambient


def test_guess_without_room_for_the_background_ring_is_refused() -> None:
    img = np.zeros((40, 40), dtype=np.float32)
    assert fit_shaded_disc(img, 10.0, 20.0, 12.0) is None
    assert fit_shaded_disc(img, 20.0, 20.0, 2.0) is None


@pytest.mark.parametrize(
    "light",
    [(0.0, -0.8, -0.6), (-0.7, -0.3, -0.65), (0.6, 0.3, -0.74), (0.0, 0.0, -1.0)],
    ids=["above", "upper-left", "lower-right", "frontal"],
)
def test_circle_for_lights_from_any_side(light: tuple[float, float, float]) -> None:
    """Light from above, the side, below or the camera (a frontal light shows no
    terminator): a 15 px sphere on a uniform background of its ambient grey (the unlit
    part of the rim invisible) is located within 0.45 px, the radius within 0.35 px."""
    rng = np.random.default_rng(7)
    cx, cy, r = 45.0 + rng.uniform(-0.5, 0.5), 44.0 + rng.uniform(-0.5, 0.5), 15.0
    bg = np.full((90, 90), 60.0, dtype=np.float32)
    img = render_sphere((90, 90), (cx, cy), r, _unit(light), 60.0, 150.0, bg, seed=3)
    fit = fit_shaded_disc(img, cx - 1.0, cy + 1.5, 0.85 * r)
    assert fit is not None
    assert math.hypot(fit.cx - cx, fit.cy - cy) < 0.45
    assert abs(fit.r - r) < 0.35
    assert fit.light[2] < 0.0  # towards the camera
