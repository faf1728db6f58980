"""The per-ray edge-model locator (detect.refine.model_edges) on profiles and images
whose edge is known analytically: a limb-darkened disc (radiance a + b·cos θ, the
simulator's IR ball), a Lambertian-like rim and a flat disc, convolved with a Gaussian.
The truth is computed independently of the locator's quadrature (adaptive quad, or
supersampled area integration in 2-D)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from ballcal.detect.refine import (
    edge_model_basis,
    model_edges,
    radial_edges,
    sample_rays,
    smooth,
)


def blurred_profile(
    s: float, e: float, sigma: float, a: float, b: float, c: float, d: float = 0.0
) -> float:
    """∫ N(s − u; σ) f(u) du of f = b outside e, a + d·(u − e) + c·√(1 − (u/e)²) inside,
    by adaptive quadrature (split at the edge)."""

    def g(u: float) -> float:
        f = b if u > e else a + d * (u - e) + c * math.sqrt(max(0.0, 1.0 - (u / e) ** 2))
        return f * math.exp(-0.5 * ((s - u) / sigma) ** 2) / (sigma * math.sqrt(2 * math.pi))

    lo, hi = s - 9 * sigma, s + 9 * sigma
    total = 0.0
    if lo < e:
        total += quad(g, lo, min(e, hi), limit=200, epsabs=1e-10)[0]
    if hi > e:
        total += quad(g, max(e, lo), hi, limit=200, epsabs=1e-10)[0]
    return total


@pytest.mark.parametrize(("e", "sigma"), [(9.0, 0.9), (18.3, 1.15), (40.7, 1.6)])
def test_sqrt_column_matches_quadrature(e: float, sigma: float) -> None:
    radii = np.arange(e - 4.0, e + 4.01, 0.5)
    basis = edge_model_basis(radii, np.array([e]), sigma)[0]  # (n, 3)
    sq = np.array([blurred_profile(s, e, sigma, 0.0, 0.0, 1.0) for s in radii])
    step = np.array([blurred_profile(s, e, sigma, 0.0, 1.0, 0.0) for s in radii])
    np.testing.assert_allclose(basis[:, 0], 1.0)
    np.testing.assert_allclose(basis[:, 1], step, atol=1e-7)
    np.testing.assert_allclose(basis[:, 2], sq, atol=1e-4)  # of a unit √ term
    ramp = edge_model_basis(radii, np.array([e]), sigma, ramp=True)[0, :, 3]
    lin = np.array([blurred_profile(s, e, sigma, 0.0, 0.0, 0.0, 1.0) for s in radii])
    np.testing.assert_allclose(ramp, lin, atol=1e-6)


@pytest.mark.parametrize(
    ("name", "a", "b", "c"),
    [
        ("limb-darkened, brighter than the wall", 150.0, 60.0, 40.0),
        ("limb-darkened, darker than the wall", 40.0, 200.0, 25.0),
        ("flat disc (a blurred step)", 180.0, 50.0, 0.0),
    ],
)
def test_locates_the_analytic_edge_on_a_1d_profile(name: str, a: float, b: float, c: float) -> None:
    e_true, sigma = 18.3, 1.15
    radii = np.arange(14.0, 22.01, 0.5)
    y = np.array([blurred_profile(s, e_true, sigma, a, b, c) for s in radii])
    m = model_edges(y[None, :], radii, 18.0, sigma0_px=1.0, curvature=False)
    assert m.ok[0], name
    assert abs(m.radius_px[0] - e_true) < 0.003, (name, m.radius_px[0])
    assert abs(m.sigma_px - sigma) < 0.01, (name, m.sigma_px)
    # the gradient peak of the same profile sits inside the edge when the limb term is on
    fine = np.arange(14.0, 22.0, 0.01)
    yf = np.interp(fine, radii, y)
    peak = fine[np.argmax(np.abs(np.gradient(yf, fine)))]
    if c > 0:
        assert peak < e_true - 0.04, (name, peak)


def test_noise_is_unbiased_and_per_ray_scatter_small() -> None:
    rng = np.random.default_rng(5)
    e_true, sigma = 18.3, 1.2
    radii = np.arange(14.0, 22.01, 0.5)
    y = np.array([blurred_profile(s, e_true, sigma, 190.0, 90.0, 45.0) for s in radii])
    noisy = y[None, :] + rng.normal(0.0, 2.0, (300, radii.size))  # 2 grey levels
    m = model_edges(noisy, radii, 18.0, sigma0_px=1.0, curvature=False)
    assert np.mean(m.ok) > 0.95
    err = m.radius_px[m.ok] - e_true
    assert abs(np.median(err)) < 0.02
    assert np.std(err) < 0.12  # px per ray at a 100-grey-level step
    assert abs(m.sigma_px - sigma) < 0.05


def test_colour_profiles_whose_channels_move_apart() -> None:
    e_true, sigma = 25.6, 1.0
    radii = np.arange(21.0, 30.01, 0.5)
    up = np.array([blurred_profile(s, e_true, sigma, 200.0, 80.0, 30.0) for s in radii])
    down = np.array([blurred_profile(s, e_true, sigma, 20.0, 120.0, 10.0) for s in radii])
    flat = np.full(radii.size, 90.0)
    prof = np.stack([up, down, flat], axis=1)[None]  # (1, n, 3): grey sum nearly flat
    m = model_edges(prof, radii, 25.0, sigma0_px=1.0, curvature=False)
    assert m.ok[0] and abs(m.radius_px[0] - e_true) < 0.005


def limb_darkened_disc(
    shape: tuple[int, int], cx: float, cy: float, e: float, limb: float = 0.2, ss: int = 8
) -> np.ndarray:
    """float32 image of a disc of radius e (px) at (cx, cy), radiance (1 − limb) +
    limb·cos θ (×200 grey levels) on a 60-grey-level wall, each pixel the mean of ss×ss
    samples."""
    h, w = shape
    off = (np.arange(ss) + 0.5) / ss - 0.5
    ys = (np.arange(h)[:, None] + off[None, :]).ravel()
    xs = (np.arange(w)[:, None] + off[None, :]).ravel()
    rho2 = ((xs[None, :] - cx) ** 2 + (ys[:, None] - cy) ** 2) / (e * e)
    inside = rho2 < 1.0
    cos = np.sqrt(np.clip(1.0 - rho2, 0.0, None))
    val = np.where(inside, 200.0 * (1.0 - limb + limb * cos), 60.0)
    return val.reshape(h, ss, w, ss).mean(axis=(1, 3)).astype(np.float32)


@pytest.mark.parametrize(("e", "limb"), [(12.4, 0.2), (18.0, 0.2), (30.7, 0.2), (18.0, 0.0)])
def test_2d_limb_darkened_disc_radius(e: float, limb: float) -> None:
    """Area-sampled disc, camera blur σ 0.8 px, the detector's own σ 0.8 px smoothing:
    the model (with the curvature shift added back) finds the radius to < 0.03 px (the
    residue is the pixel grid's: ~0.015 px per ray); for the limb-darkened disc the
    gradient peak is > 0.04 px short."""
    import cv2

    size = int(2 * e + 24)
    cx, cy = 0.5 * size + 0.37, 0.5 * size - 0.21
    img = limb_darkened_disc((size, size), cx, cy, e, limb=limb)
    img = np.asarray(cv2.GaussianBlur(img, (0, 0), 0.8), dtype=np.float32)
    sm = smooth(img)
    grad = radial_edges(
        sm, cx, cy, e, n_rays=96, r_lo=0.8, r_hi=1.2, step_px=0.25, measure_blur=True
    )
    r_grad = np.hypot(grad.pts_px[:, 0] - cx, grad.pts_px[:, 1] - cy)
    radii = np.arange(e - 4.0, e + 4.01, 0.5)
    m = model_edges(sample_rays(sm, cx, cy, grad.phi, radii), radii, e, sigma0_px=grad.blur_px)
    assert np.all(m.ok)
    assert abs(float(np.median(m.radius_px)) - e) < 0.03, np.median(m.radius_px) - e
    # σ: √(0.8² + 0.8² + 1/12) for the two Gaussians and the pixel's area, about
    assert abs(m.sigma_px - math.sqrt(1.28 + 1 / 12)) < 0.1
    if limb > 0:
        assert float(np.median(r_grad)) < e - 0.04, np.median(r_grad) - e


@pytest.mark.parametrize("sigma0", [0.8, 1.0, 1.5])
def test_blur_search_does_not_depend_on_its_start(sigma0: float) -> None:
    """The gradient-peak width that seeds σ can be 10-30 % off (small balls, shading)."""
    e_true, sigma = 18.3, 1.15
    radii = np.arange(14.0, 22.01, 0.5)
    y = np.array([blurred_profile(s, e_true, sigma, 150.0, 60.0, 40.0) for s in radii])
    m = model_edges(y[None, :], radii, 18.0, sigma0_px=sigma0, curvature=False)
    assert abs(m.sigma_px - sigma) < 0.005, m.sigma_px
    assert abs(m.radius_px[0] - e_true) < 0.005, m.radius_px[0]


@pytest.mark.parametrize(
    ("e", "sigma"), [(4.0, 1.4), (5.5, 0.6), (5.5, 2.2), (60.0, 0.4), (2.0, 2.5)]
)
def test_tabulated_sqrt_term_matches_quadrature(e: float, sigma: float) -> None:
    """The tabulated √ term against the quadrature one (which, like the model, ends at the
    centre: u > 0), from the centre to well outside, and against adaptive quadrature where
    the blur does not reach the centre (small discs reach the table's inner end; σ/e > 1
    falls back to quadrature)."""
    radii = np.arange(max(e - 6.0, 0.25), e + 4.01, 0.25)
    tab = edge_model_basis(radii, np.array([e]), sigma)[0, :, 2]
    ref = edge_model_basis(radii, np.array([e]), sigma, exact=True)[0, :, 2]
    np.testing.assert_allclose(tab, ref, atol=2e-4)
    far = radii > 6.0 * sigma
    sq = np.array([blurred_profile(s, e, sigma, 0.0, 0.0, 1.0) for s in radii[far]])
    np.testing.assert_allclose(tab[far], sq, atol=1.5e-4)


@pytest.mark.parametrize(
    ("e_true", "sigma", "r0", "noise"),
    [(5.6, 1.1, 5.5, 1.0), (9.2, 1.3, 9.0, 2.0), (18.3, 1.2, 18.0, 2.0), (41.1, 0.9, 41.4, 3.0)],
)
def test_tabulated_model_matches_the_quadrature_one(
    e_true: float, sigma: float, r0: float, noise: float
) -> None:
    """Per-ray edges and σ of the tabulated model against the quadrature model (every basis
    integrated, as before the table) on noisy profiles: within 0.002 px per ray."""
    rng = np.random.default_rng(11)
    radii = np.arange(max(r0 - 4.0, 1.0), r0 + 4.01, 0.5)
    y = np.array([blurred_profile(s, e_true, sigma, 190.0, 90.0, 45.0) for s in radii])
    noisy = y[None, :] + rng.normal(0.0, noise, (64, radii.size))
    fast = model_edges(noisy, radii, r0, sigma0_px=1.0)
    ref = model_edges(noisy, radii, r0, sigma0_px=1.0, exact=True)
    assert abs(fast.sigma_px - ref.sigma_px) < 1e-3
    np.testing.assert_array_equal(fast.ok, ref.ok)
    np.testing.assert_allclose(fast.radius_px[fast.ok], ref.radius_px[ref.ok], atol=0.002)
    np.testing.assert_allclose(fast.rms, ref.rms, rtol=1e-3, atol=1e-3)


@pytest.mark.parametrize("e", [14.0, 18.0, 30.7])
@pytest.mark.parametrize("limb", [0.0, 0.2, 0.4])
def test_limb_shift_recovers_the_rim_of_a_limb_darkened_disc(e: float, limb: float) -> None:
    """``detect.centre.limb_shift`` (the mono limb correction): on the area-sampled disc
    above, radiance (1 − limb) + limb·√(1 − ρ²/e²), blurred σ 0.8 px and smoothed, the
    gradient peaks lie up to 0.2 px inside the rim; moved by the shift read from each
    profile's ramp over its step they are within 0.03 px of it (truth: the disc's
    radius), and a plain disc (limb 0) is left within 0.02 px."""
    import cv2

    from ballcal.detect.centre import limb_shift

    size = int(2 * e + 24)
    cx, cy = 0.5 * size + 0.37, 0.5 * size - 0.21
    img = limb_darkened_disc((size, size), cx, cy, e, limb=limb)
    sm = smooth(np.asarray(cv2.GaussianBlur(img, (0, 0), 0.8), dtype=np.float32))
    g = radial_edges(sm, cx, cy, e, n_rays=96, r_lo=0.8, r_hi=1.2, step_px=0.25, measure_blur=True)
    before = float(np.median(np.hypot(g.pts_px[:, 0] - cx, g.pts_px[:, 1] - cy))) - e
    moved = g.pts_px + limb_shift(g, sm, cx, cy)
    after = float(np.median(np.hypot(moved[:, 0] - cx, moved[:, 1] - cy))) - e
    assert abs(after) < (0.02 if limb == 0 else 0.03), (before, after)
    if limb >= 0.4:
        assert before < -0.15  # what it corrects


def test_limb_table_blur_matches_scipy() -> None:
    """The limb table's FFT blur is scipy.ndimage.gaussian_filter1d's (reflected ends,
    truncated at 4σ): the same ratios and shifts to 1e-9."""
    from scipy.ndimage import gaussian_filter1d

    from ballcal.detect.centre import limb_table

    ratio, shift = limb_table()
    ds = 0.01
    s = np.arange(-30.0, 30.0, ds)
    for j, k in enumerate(np.linspace(-0.5, 1.2, 35)):
        q = gaussian_filter1d(np.where(s < 0, 1.0 + k * np.sqrt(np.maximum(-s, 0.0)), 0.0), 1 / ds)
        g = -np.gradient(q, ds)
        i = int(np.argmax(np.where(np.abs(s) < 5.0, g, -np.inf)))
        a, b, c = g[i - 1], g[i], g[i + 1]
        peak = s[i] + 0.5 * (a - c) / (a - 2 * b + c) * ds
        q4, q2, qo = np.interp([peak - 4.0, peak - 2.0, peak + 2.0], s, q)
        assert abs(shift[j] - peak) < 1e-9 and abs(ratio[j] - (q4 - q2) / (q2 - qo)) < 1e-9


def test_radial_edges_second_edge_is_the_other_step() -> None:
    """Two concentric rings of different contrast (a disc of radius 12 px, 60 grey levels,
    inside a ring to 20 px, 120 grey levels more): the strongest edge of every ray is the
    20 px one, the second (``second_px``) the 12 px one, each within 0.3 px (the
    first pass's 0.5 px sampling)."""
    import cv2

    from ballcal.detect.refine import radial_edges

    n, k = 80, 8
    yy, xx = (np.mgrid[0 : n * k, 0 : n * k] + 0.5) / k - 0.5
    cx, cy = 40.2, 39.7
    rho = np.hypot(xx - cx, yy - cy)
    hi = (rho < 20.0) * 120.0 + (rho < 12.0) * 60.0 + 30.0
    img = hi.reshape(n, k, n, k).mean(axis=(1, 3)).astype(np.float32)
    img = np.asarray(cv2.GaussianBlur(img, (0, 0), 0.8), dtype=np.float32)
    first = radial_edges(img, cx, cy, 16.0, n_rays=32, r_lo=0.45, r_hi=1.6)
    second = radial_edges(img, cx, cy, 16.0, n_rays=32, r_lo=0.45, r_hi=1.6, second_px=2.0)
    for e, want in ((first, 20.0), (second, 12.0)):
        d = np.hypot(e.pts_px[:, 0] - cx, e.pts_px[:, 1] - cy)
        assert e.valid.all()
        assert np.max(np.abs(d - want)) < 0.3, (want, d)


def _blurred_square(size: int, lo: int, hi: int, sigma_px: float) -> np.ndarray:
    """(size, size) float32 image: a 200-grey square [lo, hi)² on 50, Gaussian-blurred."""
    import cv2

    img = np.full((size, size), 50.0, dtype=np.float32)
    img[lo:hi, lo:hi] = 200.0
    return np.asarray(cv2.GaussianBlur(img, (0, 0), sigma_px), dtype=np.float32)


def test_tangential_gradient_is_zero_on_a_disc_and_analytic_on_a_corner() -> None:
    """The radial-gradient test's statistic: ~0 on a disc's rim (its gradient is radial
    everywhere); on the two straight edges of a square's corner, seen from the centre of
    the circle inscribed in the corner, the gradient is the edge's normal and the
    statistic is the median |sin| of the angle between that normal and the ray, which is
    |t − r| / √(r² + (t − r)²) at the edge point t px from the corner (analytic)."""
    import cv2

    from ballcal.detect.verify import tangential_gradient

    # disc of radius 15 px at a sub-pixel centre, 8× supersampled coverage
    cx, cy, r = 47.3, 48.6, 15.0
    disc = limb_darkened_disc((96, 96), cx, cy, r, limb=0.0)
    disc = np.asarray(cv2.GaussianBlur(disc, (0, 0), 0.8), dtype=np.float32)
    phi = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    pts = np.stack([cx + r * np.cos(phi), cy + r * np.sin(phi)], axis=1)
    assert tangential_gradient(disc, pts, cx, cy) < 0.03
    # a square's corner at (30, 30), edges along x and y; circle of radius 12 inside it
    sq = _blurred_square(96, 30, 80, 0.8)
    t = np.linspace(0.5, 12.0, 24)
    edge_pts = np.concatenate(
        [np.stack([np.full_like(t, 29.5), 30 + t], 1), np.stack([30 + t, np.full_like(t, 29.5)], 1)]
    )
    expected = float(np.median(np.abs(t - 12.0) / np.hypot(12.0, t - 12.0)))
    got = tangential_gradient(sq, edge_pts, 42.0, 42.0)
    assert expected > 0.3
    assert abs(got - expected) < 0.05, (got, expected)


# ------------------------------------------------------------ colour (JPEG 4:2:0) profiles


def test_colour_edges_located_in_luma_whatever_the_chroma_does() -> None:
    """A JPEG keeps chroma at half resolution: its edge is blurred about twice as much
    as luma's and displaced by a fraction of a pixel (where the edge falls in the 2×2
    grid). Rays whose step lies partly in luma (the shading changes it round the ball)
    and partly in a wider, shifted chroma edge: one blur σ for the colour-step
    projection puts the edge off, the luma locator finds it. Profiles by adaptive
    quadrature of the analytic rim (independent of the locator's table)."""
    from ballcal.detect.refine import luma_model_edges

    e, sy, sc, shift = 16.3, 0.95, 1.7, 0.1
    radii = np.arange(e - 4.0, e + 4.01, 0.5)
    ycc_to_rgb = np.linalg.inv(
        np.array(
            [
                [0.299, 0.587, 0.114],
                [-0.168736, -0.331264, 0.5],
                [0.5, -0.418688, -0.081312],
            ]
        )
    )
    levels = [(150, 140, 25), (120, 160, 30), (90, 150, 10), (170, 150, 0)]
    rows = []
    for k, (ay, by, cy) in enumerate(levels):
        luma = np.array([blurred_profile(s, e, sy, ay, by, cy) for s in radii])
        ec = e + shift
        cb = np.array([blurred_profile(s, ec, sc, -60.0 + 5 * k, 0.0, 0.0) for s in radii])
        cr = np.array([blurred_profile(s, ec, sc, 70.0 - 5 * k, 0.0, 0.0) for s in radii])
        rows.append(np.stack([luma, cb, cr], axis=1) @ ycc_to_rgb.T)
    prof = np.array(rows)  # (R, n, 3) RGB
    luma_fit = luma_model_edges(prof, radii, 16.0, sigma0_px=1.0, curvature=False)
    one = model_edges(prof, radii, 16.0, sigma0_px=1.0, curvature=False)
    assert np.all(luma_fit.ok)
    assert np.max(np.abs(luma_fit.radius_px - e)) < 0.01
    assert abs(luma_fit.sigma_px - sy) < 0.02
    # the single-σ colour projection is off on such rays (the test would fail on it)
    assert np.max(np.abs(one.radius_px[one.ok] - e)) > 0.05


def test_rgb_silhouette_radius_unbiased_under_rim_shading() -> None:
    """Simulated rgb frames (lab4's rgb camera, noise, JPEG q90) of a ball lit from the
    camera: the rim is darker than the middle, the Lambertian shading rising as
    √(1 − ρ²) just inside it. With the edge model on for rgb (on the luma) the mean
    silhouette radius error against the true projected outline,
    f·(asin(R/d̂) − asin(R/d)), stays within 0.03 px on each of three seeds (measured
    0.013-0.015 px); the gradient peaks (the default) read 0.040-0.069 px large: the
    shading gradient across the rim moves the gradient maximum outwards."""
    import cv2

    from ballcal.capture.render import render_frame
    from ballcal.capture.scene import Scene
    from ballcal.detect import DetectConfig, detect_frame
    from ballcal.detect.config import PerModality
    from ballcal.replay.presets import resolve_rig
    from ballcal.schemas import Modality, load_rig

    rig = load_rig(resolve_rig("lab4"))
    s = rig.sensor("rgb")
    radius = rig.ball.radius_m
    f = float(s.camera_matrix[0, 0])
    scene = Scene.default(clutter="moderate")
    scene.light_dir_ref = np.array([0.0, 0.0, -1.0])  # towards the camera
    hint = tuple(rig.ball.colour_hint_rgb)
    luma = DetectConfig(
        edge_model=PerModality({Modality.RGB: 5.5, Modality.IR: 5.5}),
        edge_model_shading=PerModality(),
    )
    for seed in range(3):
        rng = np.random.default_rng(seed)
        errs = []
        for d in (2.5, 3.5, 4.5):
            for k in range(6):
                c = np.array([rng.uniform(-0.25, 0.25) * d, rng.uniform(-0.18, 0.18) * d, d])
                c *= d / np.linalg.norm(c)
                img = render_frame(s, c, radius, rng=rng, scene=scene)
                ok, buf = cv2.imencode(".jpg", img[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 90])
                assert ok
                img = cv2.imdecode(buf, cv2.IMREAD_COLOR)[:, :, ::-1].copy()
                ob = detect_frame(
                    s, img, radius, detector="hough", hint_rgb=hint, seed=k, config=luma
                )
                assert ob.detected and ob.centre_m is not None
                d_hat = float(np.linalg.norm(ob.centre_m))
                errs.append(f * (math.asin(radius / d_hat) - math.asin(radius / d)))
        assert abs(float(np.mean(errs))) < 0.03, (seed, float(np.mean(errs)))
