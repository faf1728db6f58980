"""The shaded edge model (detect.refine.fit_rim_shading, shaded_model_edges): one
Lambertian shading for the whole ball, against analytic renderings and the simulator."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from ballcal.detect.refine import (
    RimShading,
    fit_rim_shading,
    model_edges,
    sample_rays,
    shaded_model_edges,
    smooth,
)

LIGHT_ABOVE = (0.25, -0.83, 0.5)
"""Towards the light, image x, y (down) and towards the camera: above and in front."""


def _lit_sphere(
    r: float, light: tuple[float, float, float], ambient: float, gain: float, bg: float
) -> tuple[np.ndarray, float]:
    """An orthographic Lambertian sphere of radius ``r`` px on a flat background, each
    pixel the mean of 8 × 8 exact samples: (image (H, W) float32, centre px, both axes)."""
    ss = 8
    size = int(2 * r + 24)
    c = size / 2.0
    ys, xs = (np.mgrid[0 : size * ss, 0 : size * ss] + 0.5) / ss
    dx, dy = (xs - c) / r, (ys - c) / r
    rho2 = dx * dx + dy * dy
    lv = np.asarray(light, dtype=np.float64) / np.linalg.norm(light)
    lam = np.maximum(0.0, dx * lv[0] + dy * lv[1] + np.sqrt(np.clip(1 - rho2, 0, None)) * lv[2])
    img = np.where(rho2 < 1.0, ambient + gain * lam, bg)
    img = img.reshape(size, ss, size, ss).mean(axis=(1, 3))
    return img.astype(np.float32), c - 0.5  # pixel i covers [i, i + 1)


def _profiles(
    img: np.ndarray, c: float, r: float, rng: np.random.Generator, noise: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(phi (R,), interior samples (R, 8), their radii in rim radii (8,), rim profiles
    (R, n), their radii px (n,)) of the noisy, smoothed image, as detect.centre takes
    them."""
    win = smooth(img + rng.normal(0.0, noise, img.shape).astype(np.float32))
    phi = np.linspace(0.0, 2 * math.pi, 96, endpoint=False)
    rho = np.linspace(0.5, min(0.92, 1.0 - 2.5 * 0.85 / r), 8)
    inner = sample_rays(win, c, c, phi, rho * r)[:, :, 0]
    radii = np.arange(r - 4.0, r + 4.0 + 1e-9, 0.5)
    prof = sample_rays(win, c, c, phi, radii)[:, :, 0]
    return phi, inner, rho, prof, radii


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fit_rim_shading_recovers_the_light(seed: int) -> None:
    """The light, albedo gain and ambient of an analytic sphere (noise 2 grey levels)
    from the samples inside its rim: direction within 3°, gain and ambient within 5 %."""
    img, c = _lit_sphere(17.0, LIGHT_ABOVE, 72.0, 134.0, 80.0)
    phi, inner, rho, _p, _r = _profiles(img, c, 17.0, np.random.default_rng(seed), 2.0)
    sh = fit_rim_shading(inner, rho, phi)
    assert sh is not None
    truth = np.asarray(LIGHT_ABOVE) / np.linalg.norm(LIGHT_ABOVE)
    angle = math.degrees(math.acos(min(1.0, float(np.dot(sh.light, truth)))))
    assert angle < 3.0, angle
    assert abs(sh.gain - 134.0) < 0.05 * 134.0
    assert abs(sh.ambient - 72.0) < 0.05 * 72.0


@pytest.mark.parametrize("r", [12.0, 17.0, 26.0])
@pytest.mark.parametrize(
    ("light", "bg"),
    [
        (LIGHT_ABOVE, 80.0),
        (LIGHT_ABOVE, 180.0),
        ((1.0, 0.0, 0.3), 120.0),
        ((0.0, -1.0, 0.2), 100.0),
    ],
)
def test_shaded_edges_locate_the_rim_of_a_lit_sphere(
    r: float, light: tuple[float, float, float], bg: float
) -> None:
    """An analytic Lambertian sphere (8 × 8 supersampled, smoothed like the detector's
    window) lit from above, from the side or grazing from above, its lit rim brighter
    than the background and its dark rim about as dark as it, or the lit rim as bright
    as the background (180): the shaded model, its shading fitted inside the rim, reads
    the mean edge within 0.02 px of the true radius and each quarter of the rim within
    0.04 px; the per-ray limb model (a free √ term per ray, no ramp) reads some quarter
    more than 0.06 px inside (measured 0.07-0.32 px)."""
    img, c = _lit_sphere(r, light, 72.0, 134.0, bg)
    phi, inner, rho, prof, radii = _profiles(img, c, r, np.random.default_rng(0), 0.0)
    sh = fit_rim_shading(inner, rho, phi)
    assert sh is not None
    m = shaded_model_edges(prof, radii, r, phi, sh, sigma0_px=0.85)
    assert np.all(m.ok)
    err = m.radius_px - r
    quarters = [float(np.mean(err[q * 24 : (q + 1) * 24])) for q in range(4)]
    assert abs(float(np.mean(err))) < 0.02, float(np.mean(err))
    assert max(abs(q) for q in quarters) < 0.04, quarters
    plain = model_edges(prof, radii, r, sigma0_px=0.85)
    plain_q = [float(np.nanmean((plain.radius_px - r)[q * 24 : (q + 1) * 24])) for q in range(4)]
    assert min(plain_q) < -0.06, plain_q


def test_flat_disc_is_a_blurred_step() -> None:
    """No shading (gain 0): the shaded model is the blurred step; on a noise-free
    analytic disc its mean edge is within 0.005 px of the radius, each ray within 0.03 px
    (the pixel grid)."""
    r = 14.0
    img, c = _lit_sphere(r, (0.0, 0.0, 1.0), 150.0, 0.0, 60.0)
    phi, _inner, _rho, prof, radii = _profiles(img, c, r, np.random.default_rng(0), 0.0)
    flat = RimShading(ambient=150.0, gain=0.0, light=(0.0, 0.0, 1.0), rms=0.0)
    m = shaded_model_edges(prof, radii, r, phi, flat, sigma0_px=0.85)
    assert np.all(m.ok)
    assert abs(float(np.mean(m.radius_px)) - r) < 0.005
    assert np.max(np.abs(m.radius_px - r)) < 0.03


def _render_errors(config: Any, seeds: range) -> list[tuple[float, float, float]]:
    """(mean radius error px, mean bearing error along the light's image direction px,
    median |radius error| px) per seed: lab4's mono camera, the default room, noise and
    JPEG q90, 8 balls at 2.5-4.5 m lit from above and 8 lit from the side."""
    import cv2

    from ballcal.capture.render import render_frame
    from ballcal.capture.scene import Scene
    from ballcal.detect import detect_frame
    from ballcal.replay.presets import resolve_rig
    from ballcal.schemas import load_rig

    rig = load_rig(resolve_rig("lab4"))
    s = rig.sensor("mono")
    radius = rig.ball.radius_m
    f = float(s.camera_matrix[0, 0])
    out = []
    for seed in seeds:
        rng = np.random.default_rng(seed)
        dr, along = [], []
        for light_ref in ((0.3, -1.0, -0.6), (1.0, 0.0, -0.3)):
            scene = Scene.default(clutter="moderate")
            scene.light_dir_ref = np.asarray(light_ref) / np.linalg.norm(light_ref)
            for d in (2.5, 3.5, 4.5, 3.0):
                for k in range(2):
                    c = np.array([rng.uniform(-0.25, 0.25) * d, rng.uniform(-0.18, 0.18) * d, d])
                    c *= d / np.linalg.norm(c)
                    img = render_frame(s, c, radius, rng=rng, scene=scene)
                    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
                    assert ok
                    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED).copy()
                    ob = detect_frame(s, img, radius, detector="hough", seed=k, config=config)
                    if ob.centre_m is None:
                        continue
                    d_hat = float(np.linalg.norm(ob.centre_m))
                    dr.append(f * (math.asin(radius / d_hat) - math.asin(radius / d)))
                    e = f * (ob.centre_m[:2] / ob.centre_m[2] - c[:2] / c[2])
                    lit = np.asarray(light_ref[:2]) / np.linalg.norm(light_ref[:2])
                    along.append(float(e @ lit))
        out.append((float(np.mean(dr)), float(np.mean(along)), float(np.median(np.abs(dr)))))
    return out


def test_mono_silhouette_under_directional_light_against_simulator_truth() -> None:
    """Simulated mono frames lit from above and from the side (shading across the lit
    rim, the walls behind it about as bright): with the shaded edge model
    (``edge_model_shading: {mono: 8}``) the mean radius error against the true outline,
    f·(asin(R/d̂) − asin(R/d)), is within 0.02 px on each of three seeds (measured
    −0.012…+0.012) and the centre is pulled towards the dark side by less than 0.045 px
    on average (measured 0.001-0.032); the default gradient peaks with the limb shift
    fail both on every seed (−0.028…−0.040 px, 0.055-0.078 px)."""
    from ballcal.detect import DetectConfig
    from ballcal.detect.config import PerModality
    from ballcal.schemas import Modality

    def good(mean_dr: float, along: float) -> bool:
        return abs(mean_dr) < 0.02 and along > -0.045

    shaded = DetectConfig(edge_model_shading=PerModality({Modality.MONO: 8.0}))
    new = _render_errors(shaded, range(3))
    assert all(good(m, a) for m, a, _med in new), new
    old = _render_errors(None, range(3))
    assert not any(good(m, a) for m, a, _med in old), old
