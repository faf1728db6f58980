"""Geometry of detection against analytic truth: cone fit, sphere fit, covariances, rays."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from ballcal.detect import (
    DetectError,
    fit_cone,
    fit_sphere_known_radius,
    pixels_to_rays,
    ransac_cone,
)
from ballcal.detect.geometry import combine_estimates, project_points
from ballcal.schemas import Rig
from ballcal.schemas.rig import DistortionModel


def tangent_rays(centre_m: np.ndarray, radius_m: float, n: int, phase: float = 0.3) -> np.ndarray:
    """(n, 3) unit rays tangent to the sphere, built from first principles: each ray points
    at a point of the tangent circle, which lies at distance sqrt(d² − R²) from the origin."""
    d = float(np.linalg.norm(centre_m))
    a = centre_m / d
    t = math.sqrt(d * d - radius_m * radius_m)  # tangent length
    rho = radius_m * t / d  # radius of the tangency circle
    h = t * t / d  # its distance from the origin along a
    e1 = np.cross(a, [0.3, 1.0, 0.1])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    phi = phase + np.linspace(0, 2 * math.pi, n, endpoint=False)
    pts = h * a + rho * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    # every point really is on the sphere and tangent: |p - c| = R and p·(p - c) = 0
    assert np.allclose(np.linalg.norm(pts - centre_m, axis=1), radius_m, atol=1e-12)
    assert np.allclose(np.einsum("ij,ij->i", pts, pts - centre_m), 0.0, atol=1e-12)
    rays: np.ndarray = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    return rays


@pytest.mark.parametrize(
    "centre",
    [(0.0, 0.0, 2.0), (1.2, -0.8, 3.0), (-2.5, 1.5, 1.8), (0.05, 0.02, 7.9)],
)
def test_cone_fit_exact_on_exact_silhouette(centre: tuple[float, float, float]) -> None:
    c = np.array(centre)
    radius = 0.12
    rays = tangent_rays(c, radius, 40)
    fit = fit_cone(rays)
    assert np.linalg.norm(fit.centre_m(radius) - c) < 1e-9
    assert abs(fit.half_angle_rad - math.asin(radius / np.linalg.norm(c))) < 1e-12
    # partial arc (a quarter of the silhouette) is still exact
    part = fit_cone(rays[:10])
    assert np.linalg.norm(part.centre_m(radius) - c) < 1e-9


def test_naive_depth_is_biased_off_axis_but_cone_is_not() -> None:
    """Z = f·R/r from the image circle is biased off-axis; the cone is exact."""
    rig_like_f = 540.0
    c = np.array([1.5, 0.9, 2.5])  # ~35° off axis
    radius = 0.12
    rays = tangent_rays(c, radius, 64)
    pix = rig_like_f * rays[:, :2] / rays[:, 2:3]
    # naive: least-squares circle radius in the (undistorted) image
    x, y = pix[:, 0], pix[:, 1]
    a = np.stack([x, y, np.ones_like(x)], axis=1)
    sol, *_ = np.linalg.lstsq(a, x * x + y * y, rcond=None)
    r_img = math.sqrt(sol[2] + (sol[0] / 2) ** 2 + (sol[1] / 2) ** 2)
    z_naive = rig_like_f * radius / r_img
    assert abs(z_naive - c[2]) / c[2] > 0.01  # > 1 % off
    assert np.linalg.norm(fit_cone(rays).centre_m(radius) - c) < 1e-9


def test_ransac_cone_rejects_outliers() -> None:
    rng = np.random.default_rng(4)
    c = np.array([0.4, -0.2, 3.0])
    rays = tangent_rays(c, 0.12, 80)
    f = 600.0
    noisy = rays + rng.normal(0, 0.05 / f, rays.shape)
    bad = rng.choice(80, 16, replace=False)
    a = c / np.linalg.norm(c)
    radial = rays[bad] - (rays[bad] @ a)[:, None] * a
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    step_px = rng.uniform(4, 20, 16) * rng.choice([-1, 1], 16)
    noisy[bad] += radial * (step_px / f)[:, None]  # clutter edges 4-20 px off the silhouette
    noisy /= np.linalg.norm(noisy, axis=1, keepdims=True)
    fit, mask = ransac_cone(noisy, threshold_rad=0.5 / f, rng=rng)
    assert not mask[bad].any()
    assert mask.sum() >= 60
    err = np.linalg.norm(fit.centre_m(0.12) - c)
    assert err < 0.003 * np.linalg.norm(c)  # 0.05 px noise: well under 0.3 % of range
    plain = fit_cone(noisy).centre_m(0.12)
    assert np.linalg.norm(plain - c) > 5 * err  # the outliers really would hurt


def test_cone_fit_needs_three_rays() -> None:
    with pytest.raises(DetectError, match="at least 3"):
        fit_cone(np.array([[0.0, 0.0, 1.0], [0.1, 0.0, 0.995]]))


def test_cone_covariance_is_largest_along_the_ray() -> None:
    rng = np.random.default_rng(1)
    c = np.array([0.6, 0.3, 3.0])
    f = 540.0
    rays = tangent_rays(c, 0.12, 64)
    rays = rays + rng.normal(0, 0.2 / f, rays.shape)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    fit = fit_cone(rays)
    cov = fit.centre_covariance_m2(0.12)
    w, v = np.linalg.eigh(cov)
    major = v[:, -1]
    u = c / np.linalg.norm(c)
    assert abs(major @ u) > 0.99  # the major axis is the viewing ray
    assert w[-1] > 100 * w[-2]  # much larger along it than across (≈ (d/R)² here)
    # calibrated: Monte Carlo spread of the centre over noise draws matches the covariance
    centres = []
    clean = tangent_rays(c, 0.12, 64)
    for _ in range(300):
        r = clean + rng.normal(0, 0.2 / f, clean.shape)
        r /= np.linalg.norm(r, axis=1, keepdims=True)
        centres.append(fit_cone(r).centre_m(0.12))
    sd_along = float(np.std(np.array(centres) @ u))
    assert sd_along == pytest.approx(math.sqrt(w[-1]), rel=0.35)


def sphere_cap_points(
    centre: np.ndarray, radius: float, n: int, rng: np.random.Generator
) -> np.ndarray:
    """(n, 3) points of the sphere's surface visible from the origin (front cap)."""
    out = []
    while len(out) < n:
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        p = centre + radius * d
        if d @ (p - 0) < 0:  # normal faces the camera
            out.append(p)
    return np.array(out)


def test_sphere_fit_on_synthetic_depth() -> None:
    rng = np.random.default_rng(2)
    c = np.array([0.3, -0.1, 2.0])
    pts = sphere_cap_points(c, 0.12, 600, rng)
    exact = fit_sphere_known_radius(pts, 0.12, rng=rng)
    assert np.linalg.norm(exact.centre_m - c) < 1e-7
    # behind the visible surface, not the mirror solution in front of it
    assert np.linalg.norm(exact.centre_m) > np.linalg.norm(pts, axis=1).mean()
    # with 2 mm depth noise along the rays and 20 % of wild pixels
    noisy = pts * (1 + rng.normal(0, 0.002, (600, 1)) / np.linalg.norm(pts, axis=1, keepdims=True))
    wild = rng.choice(600, 120, replace=False)
    noisy[wild] *= rng.uniform(1.05, 1.6, (120, 1))  # background leaking in
    fit = fit_sphere_known_radius(noisy, 0.12, rng=rng, threshold_m=0.01)
    assert np.linalg.norm(fit.centre_m - c) < 0.002  # ≤ 2 mm at 2 m
    assert fit.inliers[wild].mean() < 0.1
    w, _v = np.linalg.eigh(fit.cov_m2)
    assert w[0] > 0.0 and math.sqrt(w[-1]) < 0.005


def test_sphere_fit_scores_hypotheses_like_the_distances(monkeypatch: pytest.MonkeyPatch) -> None:
    """The RANSAC score from ‖p‖² + ‖c‖² − 2 p·c against (R ± t)² picks the sphere the
    explicit distances |‖p − c‖ − R| < t pick (the same fit as counting them one by one),
    and finds a sphere among 22 % wild points."""
    rng = np.random.default_rng(4)
    c = np.array([-0.2, 0.1, 1.4])
    pts = sphere_cap_points(c, 0.12, 900, rng)
    pts *= 1 + rng.normal(0, 0.0015, (900, 1)) / np.linalg.norm(pts, axis=1, keepdims=True)
    wild = rng.choice(900, 200, replace=False)
    pts[wild] *= rng.uniform(1.05, 1.5, (200, 1))
    fit = fit_sphere_known_radius(pts, 0.12, rng=np.random.default_rng(1), threshold_m=0.01)
    assert np.linalg.norm(fit.centre_m - c) < 0.001
    assert fit.inliers[wild].mean() < 0.1
    # the hypotheses the fit drew, scored by explicit distances, choose the same sphere
    from ballcal.detect import geometry

    drawn: list[np.ndarray] = []
    real = geometry._spheres_from_triples

    def spy(tri: np.ndarray, radius_m: float) -> np.ndarray:
        drawn.append(real(tri, radius_m))
        return drawn[-1]

    monkeypatch.setattr(geometry, "_spheres_from_triples", spy)
    again = geometry.fit_sphere_known_radius(
        pts, 0.12, rng=np.random.default_rng(1), threshold_m=0.01
    )
    assert np.array_equal(again.centre_m, fit.centre_m)
    cands = drawn[0]
    d = np.abs(np.linalg.norm(pts[None] - cands[:, None], axis=2) - 0.12)
    best = cands[int(np.argmax((d < 0.01).sum(axis=1)))]
    start = np.abs(np.linalg.norm(pts - best, axis=1) - 0.12) < 0.01
    assert start[fit.inliers].mean() > 0.97  # the explicit count's sphere seeds this fit


def test_disc_lattice_keeps_every_pixel_of_a_small_disc_and_800_of_a_large_one() -> None:
    from ballcal.detect.geometry import disc_lattice

    w, h = 640, 480
    yy, xx = np.mgrid[0:h, 0:w]

    def disc(cx: float, cy: float, r: float) -> set[tuple[int, int]]:
        m = (xx - cx) ** 2 + (yy - cy) ** 2 <= r * r
        return set(zip(xx[m].tolist(), yy[m].tolist(), strict=True))

    xs, ys = disc_lattice(100.4, 50.7, 15.0, w, h, 800)  # π·15² = 707 px: all of them
    assert set(zip(xs.tolist(), ys.tolist(), strict=True)) == disc(100.4, 50.7, 15.0)
    for cx, cy, r in ((320.3, 240.8, 90.0), (20.5, 460.2, 70.0)):  # one cut by the border
        xs, ys = disc_lattice(cx, cy, r, w, h, 800)
        got = set(zip(xs.tolist(), ys.tolist(), strict=True))
        full = disc(cx, cy, r)
        assert got <= full and len(got) == xs.size  # inside, distinct
        expected = 800 * len(full) / (math.pi * r * r)  # the part inside the image
        assert abs(xs.size - expected) < 0.08 * expected, (xs.size, expected)
        step = math.sqrt(math.pi * r * r / 800)
        gaps = np.diff(np.unique(xs))
        assert gaps.min() >= math.floor(step) and gaps.max() <= math.ceil(step)
        again = disc_lattice(cx, cy, r, w, h, 800)
        assert np.array_equal(again[0], xs) and np.array_equal(again[1], ys)


def _disc_cap(
    centre: np.ndarray, radius: float, sphere_radius: float, n: int, rng: np.random.Generator
) -> np.ndarray:
    """(n, 3) points where rays through the central 85 % of the ball's image disc (as the
    depth detector samples it) meet the near surface of a sphere of ``sphere_radius``."""
    d = float(np.linalg.norm(centre))
    u = centre / d
    e1 = np.cross(u, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    ang = 0.85 * math.asin(radius / d) * np.sqrt(rng.random(n))
    phi = 2 * math.pi * rng.random(n)
    v = u + np.tan(ang)[:, None] * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    b = v @ centre
    s = b - np.sqrt(b * b - (d * d - sphere_radius**2))
    pts: np.ndarray = v * s[:, None]
    return pts


def test_sphere_fit_range_is_unbiased_under_depth_noise() -> None:
    """Kinect-like depth noise (σ = 1.2 mm + 1.9 mm/m² (z − 0.4)², 23 mm at 4 m) along the
    rays: the fitted centre's range is unbiased (the surface-distance fit it replaces came
    out 2.9 mm short at 4 m, 9 mm at 4.75 m), over 3 seeds × 150 fits."""
    for seed in range(3):
        rng = np.random.default_rng(seed)
        for d in (2.0, 4.0):
            c = np.array([0.2, -0.1, 1.0])
            c *= d / np.linalg.norm(c)
            errs = []
            for _ in range(150):
                pts = _disc_cap(c, 0.12, 0.12, 300, rng)
                sig = 0.0012 + 0.0019 * (pts[:, 2] - 0.4) ** 2
                noisy = pts * (1 + rng.normal(size=300) * sig / pts[:, 2])[:, None]
                fit = fit_sphere_known_radius(noisy, 0.12, rng=rng)
                errs.append(float(np.linalg.norm(fit.centre_m)) - d)
            e = np.array(errs)
            sem = float(e.std()) / math.sqrt(e.size)
            assert abs(float(e.mean())) < max(3 * sem, 1e-4), (seed, d, e.mean(), sem)
            assert float(e.std()) < (0.0005 if d < 3 else 0.003), (seed, d, e.std())


def test_sphere_fit_on_a_sphere_of_another_radius_matches_the_cap_gain() -> None:
    """A sphere of radius r₀ fitted to the cap of a sphere of radius R (a depth image read
    3 % long, or a ball 2.5 % larger than assumed): its centre lies η (R − r₀) nearer than
    the nearest surface point + r₀, with the η the joint solve's depth model uses
    (analytic, :data:`calibrate.joint.DEPTH_CAP_GAIN`), within 20 %."""
    from ballcal.calibrate.joint import DEPTH_CAP_GAIN

    rng = np.random.default_rng(4)
    for d, big in ((2.5, 1.03), (4.0, 1.025), (3.0, 0.97)):
        c = np.array([0.1, 0.2, 1.0])
        c *= d / np.linalg.norm(c)
        radius = 0.12 * big
        pts = _disc_cap(c, radius, radius, 800, rng)
        fit = fit_sphere_known_radius(pts, 0.12, rng=rng)
        nearest_plus_r0 = d - radius + 0.12
        pull = nearest_plus_r0 - float(np.linalg.norm(fit.centre_m))
        eta = pull / (radius - 0.12)
        assert eta == pytest.approx(DEPTH_CAP_GAIN, rel=0.2), (d, big, eta)


def test_sphere_fit_needs_points() -> None:
    with pytest.raises(DetectError, match="at least 6"):
        fit_sphere_known_radius(np.zeros((3, 3)), 0.1, rng=np.random.default_rng(0))


def test_combine_estimates_is_information_weighted() -> None:
    a, b = np.array([0.0, 0.0, 2.0]), np.array([0.0, 0.0, 2.1])
    ca, cb = np.eye(3) * 1e-6, np.eye(3) * 9e-6
    m, cov = combine_estimates(a, ca, b, cb)
    assert m[2] == pytest.approx(2.0 + 0.1 * 0.1, abs=1e-12)  # weights 9:1
    assert cov[2, 2] == pytest.approx(0.9e-6)


@pytest.mark.parametrize("model", ["plumb_bob", "equidistant", "none"])
def test_rays_invert_opencv_projection(lab_rig: Rig, model: str) -> None:
    s = lab_rig.sensor("ir")  # the strongest distortion of the rig
    if model == "equidistant":
        s = dataclasses.replace(
            s,
            distortion_model=DistortionModel.EQUIDISTANT,
            distortion_coefficients=np.array([-0.05, 0.01, -0.002, 0.0005]),
        )
    elif model == "none":
        s = dataclasses.replace(
            s, distortion_model=DistortionModel.NONE, distortion_coefficients=np.zeros(0)
        )
    rng = np.random.default_rng(0)
    p = np.stack([rng.uniform(-0.5, 0.5, 200), rng.uniform(-0.4, 0.4, 200), np.ones(200)], 1)
    px = project_points(s, p)  # cv2.projectPoints / cv2.fisheye.projectPoints
    rays = pixels_to_rays(s, px)
    truth = p / np.linalg.norm(p, axis=1, keepdims=True)
    ang = np.arccos(np.clip(np.einsum("ij,ij->i", rays, truth), -1, 1))
    assert ang.max() * s.camera_matrix[0, 0] < 1e-5  # < 1e-5 px
