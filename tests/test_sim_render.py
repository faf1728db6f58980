"""Single rendered frames against analytic projection of the sphere.

Truth, independent of the renderer:
* a pinhole camera sees a sphere as the conic ``x^T A x = 0`` with
  ``A = K^-T ((|c|^2 - r^2) I - c c^T) K^-1``: its centre, area and second
  moments (a uniform ellipse has covariance ``k/4 M^-1``) are closed-form;
* with distortion, the silhouette is the polygon of the occluding contour's
  points projected by OpenCV's ``cv2.projectPoints`` (area and centroid by the
  shoelace formula);
* depth is the first ray-sphere intersection along rays from ``cv2.undistortPoints``.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ballcal.capture import Scene, ball_layer, depth_noise_std_m, render_frame, sphere_rim_points
from ballcal.schemas import DistortionModel, Rig, SensorSpec


def _pinhole(sensor: SensorSpec) -> SensorSpec:
    return dataclasses.replace(
        sensor, distortion_model=DistortionModel.NONE, distortion_coefficients=np.zeros(0)
    )


def _analytic_ellipse(
    k: np.ndarray, c: np.ndarray, r: float
) -> tuple[np.ndarray, float, np.ndarray]:
    """Centre (2,), area (px^2) and covariance (2, 2) of the sphere's image (pinhole)."""
    a_norm = (c @ c - r * r) * np.eye(3) - np.outer(c, c)
    kinv = np.linalg.inv(k)
    a = kinv.T @ a_norm @ kinv
    m = a[:2, :2]
    b = a[:2, 2]
    f = a[2, 2]
    u0 = -np.linalg.solve(m, b)
    kk = u0 @ m @ u0 - f
    # inside points give x^T A x < 0, so M is positive definite and kk > 0
    lam = np.linalg.eigvalsh(m)
    area = np.pi * kk / np.sqrt(lam[0] * lam[1])
    cov = kk / 4 * np.linalg.inv(m)
    return u0, float(area), cov


def _moments(layer: object) -> tuple[np.ndarray, float, np.ndarray]:
    cov_img = layer.coverage  # type: ignore[attr-defined]
    h, w = cov_img.shape
    v, u = np.mgrid[0:h, 0:w].astype(float)
    u += layer.x0  # type: ignore[attr-defined]
    v += layer.y0  # type: ignore[attr-defined]
    area = cov_img.sum()
    cu = (cov_img * u).sum() / area
    cv = (cov_img * v).sum() / area
    du, dv = u - cu, v - cv
    cov = (
        np.array(
            [
                [(cov_img * du * du).sum(), (cov_img * du * dv).sum()],
                [(cov_img * du * dv).sum(), (cov_img * dv * dv).sum()],
            ]
        )
        / area
    )
    return np.array([cu, cv]), float(area), cov


CENTRES = [
    (0.0, 0.0, 2.5),  # on axis: a circle
    (0.9, 0.6, 2.2),  # far off axis: a clear ellipse
    (-0.5, 0.3, 1.2),  # near and large
    (0.2, -0.1, 5.5),  # far and small (~12 px radius)
]


@pytest.mark.parametrize("centre", CENTRES)
def test_silhouette_matches_analytic_conic(
    lab_rig: Rig, centre: tuple[float, float, float]
) -> None:
    sensor = _pinhole(lab_rig.sensor("rgb"))
    r = lab_rig.ball.radius_m
    c = np.array(centre)
    layer = ball_layer(sensor, c, r)
    assert layer is not None
    got_c, got_area, got_cov = _moments(layer)
    want_c, want_area, want_cov = _analytic_ellipse(sensor.camera_matrix, c, r)
    np.testing.assert_allclose(got_c, want_c, atol=0.01)  # px
    assert got_area == pytest.approx(want_area, rel=1e-3)
    # semi-axes from the covariance eigenvalues (a = 2 sqrt(lambda) for a uniform ellipse)
    got_axes = 2 * np.sqrt(np.linalg.eigvalsh(got_cov))
    want_axes = 2 * np.sqrt(np.linalg.eigvalsh(want_cov))
    np.testing.assert_allclose(got_axes, want_axes, atol=0.03)  # px
    if centre == CENTRES[1]:
        assert want_axes[1] - want_axes[0] > 2.0  # the case really is an ellipse


@pytest.mark.parametrize("name", ["rgb", "mono", "ir"])
def test_distorted_silhouette_matches_projected_contour(lab_rig: Rig, name: str) -> None:
    import cv2

    sensor = lab_rig.sensor(name)
    r = lab_rig.ball.radius_m
    for centre in ([0.7, 0.45, 2.3], [-0.3, 0.2, 3.0]):
        c = np.array(centre)
        layer = ball_layer(sensor, c, r)
        assert layer is not None
        got_c, got_area, _ = _moments(layer)
        rim = sphere_rim_points(c, r, 2000)
        uv, _ = cv2.projectPoints(
            rim, np.zeros(3), np.zeros(3), sensor.camera_matrix, sensor.distortion_coefficients
        )
        uv = uv.reshape(-1, 2)
        x, y = uv[:, 0], uv[:, 1]
        xs, ys = np.roll(x, -1), np.roll(y, -1)
        cross = x * ys - xs * y
        area = cross.sum() / 2
        cx = ((x + xs) * cross).sum() / (6 * area)
        cy = ((y + ys) * cross).sum() / (6 * area)
        assert got_area == pytest.approx(abs(area), rel=3e-3)
        np.testing.assert_allclose(got_c, [cx, cy], atol=0.015)


def test_rendered_image_changes_only_inside_the_silhouette(lab_rig: Rig) -> None:
    sensor = lab_rig.sensor("rgb")
    scene = Scene.default(clutter="moderate")
    c = np.array([0.4, 0.2, 2.0])
    rng = np.random.default_rng(0)
    with_ball = render_frame(sensor, c, 0.12, rng=rng, scene=scene, noise=False).astype(int)
    without = render_frame(
        sensor, c, 0.12, rng=rng, scene=scene, noise=False, visible=False
    ).astype(int)
    changed = np.abs(with_ball - without).max(axis=2) > 0
    layer = ball_layer(sensor, c, 0.12)
    assert layer is not None
    cover = np.zeros(changed.shape)
    h, w = layer.shape
    cover[layer.y0 : layer.y0 + h, layer.x0 : layer.x0 + w] = layer.coverage
    assert not (changed & (cover == 0)).any()
    assert changed[cover > 0.9].all()
    # the ball is the orange of the rig's colour hint: red > green > blue inside
    inside = with_ball[cover == 1]
    assert (inside[:, 0] > inside[:, 1]).mean() > 0.95
    assert (inside[:, 1] >= inside[:, 2]).mean() > 0.95


def _depth_sensor(rig: Rig) -> SensorSpec:
    # the lab depth camera with lens distortion, to exercise the ray grid
    return dataclasses.replace(
        rig.sensor("depth"),
        distortion_model=DistortionModel.PLUMB_BOB,
        distortion_coefficients=np.array([0.1, -0.2, 0.001, 0.0005, 0.05]),
    )


def _true_depth(sensor: SensorSpec, c: np.ndarray, r: float) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    h, w = sensor.height_px, sensor.width_px
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    pix = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    xy = cv2.undistortPoints(
        pix, sensor.camera_matrix, sensor.distortion_coefficients, criteria=crit
    ).reshape(h, w, 2)
    x, y = xy[..., 0], xy[..., 1]
    a = x * x + y * y + 1
    b = x * c[0] + y * c[1] + c[2]
    disc = b * b - a * (c @ c - r * r)
    z = np.where(disc > 0, (b - np.sqrt(np.maximum(disc, 0))) / a, np.nan)
    # signed margin to the silhouette in pixels (approx.): angle to the cone / pixel angle
    d = np.stack([x, y, np.ones_like(x)], axis=-1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    theta = np.arccos(np.clip(d @ (c / np.linalg.norm(c)), -1, 1))
    margin_px = (theta - np.arcsin(r / np.linalg.norm(c))) * sensor.camera_matrix[0, 0]
    return z, margin_px


def test_depth_matches_ray_sphere_geometry(lab_rig: Rig) -> None:
    sensor = _depth_sensor(lab_rig)
    r = lab_rig.ball.radius_m
    c = np.array([0.5, -0.2, 1.8])
    img = render_frame(
        sensor, c, r, rng=np.random.default_rng(0), scene=Scene.default("none"), noise=False
    )
    assert img.dtype == np.uint16
    assert img.shape == (sensor.height_px, sensor.width_px)
    z_true, margin = _true_depth(sensor, c, r)
    inside = margin < -1.0
    outside = margin > 1.0
    assert inside.sum() > 3000
    z_img = img.astype(float) / 1000.0
    err = np.abs(z_img[inside] - z_true[inside])
    assert err.max() <= 0.0005 + 1e-9  # rounding to whole millimetres only
    # outside the silhouette the wall behind is seen, far beyond the ball
    assert (z_img[outside & (img > 0)] > c[2] + r).all()


def test_depth_noise_grows_with_range_and_edges_drop_out(lab_rig: Rig) -> None:
    sensor = lab_rig.sensor("depth")
    r = lab_rig.ball.radius_m
    scene = Scene.default("none")
    stds = []
    for z in (1.0, 3.5):
        c = np.array([0.0, 0.0, z])
        z_true, margin = _true_depth(sensor, c, r)
        errs = []
        edge_holes = edge_total = 0
        for seed in range(6):
            img = render_frame(sensor, c, r, rng=np.random.default_rng(seed), scene=scene)
            zi = img.astype(float) / 1000
            inner = (margin < -2) & (img > 0)
            errs.append(zi[inner] - z_true[inner])
            ring = np.abs(margin) < 0.3
            edge_holes += int((img[ring] == 0).sum())
            edge_total += int(ring.sum())
        e = np.concatenate(errs)
        stds.append(float(e.std()))
        want = float(depth_noise_std_m(np.array(z)))
        assert e.std() == pytest.approx(want, rel=0.25)
        assert abs(e.mean()) < 0.3 * want + 0.0003
        assert edge_holes / edge_total > 0.3  # mixed pixels at the silhouette drop out
    assert stds[1] > 2 * stds[0]


def test_depth_out_of_working_range_is_invalid(lab_rig: Rig) -> None:
    sensor = lab_rig.sensor("depth")  # working range 0.5 - 5 m
    img = render_frame(
        sensor,
        np.array([0.0, 0.0, 0.35]),
        0.05,
        rng=np.random.default_rng(0),
        scene=Scene.default("none"),
        noise=False,
    )
    cy, cx = sensor.height_px // 2, sensor.width_px // 2
    assert img[cy, cx] == 0


def test_ball_outside_the_view_leaves_the_background(lab_rig: Rig) -> None:
    sensor = lab_rig.sensor("rgb")
    scene = Scene.default("low")
    rng = np.random.default_rng(0)
    behind = render_frame(sensor, np.array([0, 0, -2.0]), 0.12, rng=rng, scene=scene, noise=False)
    bg = render_frame(
        sensor, np.array([0, 0, 2.0]), 0.12, rng=rng, scene=scene, noise=False, visible=False
    )
    np.testing.assert_array_equal(behind, bg)
    assert ball_layer(sensor, np.array([5.0, 0, 1.0]), 0.12) is None


def test_modalities_and_noise_by_seed(lab_rig: Rig) -> None:
    c = np.array([0.1, 0.1, 2.5])
    scene = Scene.for_rig(lab_rig, clutter="moderate", seed=3)
    shapes = {}
    for s in lab_rig.sensors:
        a = render_frame(s, c, 0.12, rng=np.random.default_rng(7), scene=scene)
        b = render_frame(s, c, 0.12, rng=np.random.default_rng(7), scene=scene)
        d = render_frame(s, c, 0.12, rng=np.random.default_rng(8), scene=scene)
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, d)
        shapes[s.modality.value] = (a.shape, a.dtype)
    assert shapes["rgb"] == ((480, 640, 3), np.dtype(np.uint8))
    assert shapes["mono"] == ((480, 752), np.dtype(np.uint8))
    assert shapes["ir"] == ((256, 320), np.dtype(np.uint8))
    assert shapes["depth"] == ((480, 640), np.dtype(np.uint16))


def test_ir_ball_is_warm_against_the_room(lab_rig: Rig) -> None:
    sensor = lab_rig.sensor("ir")
    c = np.array([0.0, 0.0, 2.5])
    img = render_frame(sensor, c, 0.12, rng=np.random.default_rng(0), scene=Scene.default("high"))
    layer = ball_layer(sensor, c, 0.12)
    assert layer is not None
    h, w = layer.shape
    patch = img[layer.y0 : layer.y0 + h, layer.x0 : layer.x0 + w].astype(float)
    inside = patch[layer.coverage == 1].mean()
    outside = np.delete(img.ravel(), []).astype(float).mean()
    assert inside - outside > 60


def _changed(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.abs(a.astype(int) - b.astype(int))
    return (d.max(axis=2) if d.ndim == 3 else d) > 0


def test_motion_blur_smears_the_ball_along_its_path(lab_rig: Rig) -> None:
    sensor = _pinhole(lab_rig.sensor("rgb"))
    scene = Scene.default("none")
    rng = np.random.default_rng(0)
    c = np.array([0.0, 0.0, 2.5])
    path = c + np.linspace(-0.05, 0.05, 9)[:, None] * np.array([1.0, 0.0, 0.0])
    kw = {"rng": rng, "scene": scene, "noise": False}
    empty = render_frame(sensor, c, 0.12, visible=False, **kw)
    sharp = _changed(render_frame(sensor, c, 0.12, **kw), empty)
    blurred = _changed(render_frame(sensor, c, 0.12, blur_path_sensor_m=path, **kw), empty)
    width = lambda m: np.ptp(np.nonzero(m.any(axis=0))[0])  # noqa: E731
    height = lambda m: np.ptp(np.nonzero(m.any(axis=1))[0])  # noqa: E731
    smear_px = 0.10 * sensor.camera_matrix[0, 0] / 2.5  # the path's length, projected
    assert width(blurred) - width(sharp) == pytest.approx(smear_px, abs=2.0)
    assert abs(height(blurred) - height(sharp)) <= 1


def test_lighting_gain_scales_the_image(lab_rig: Rig) -> None:
    sensor = lab_rig.sensor("mono")
    scene = Scene.default("low")
    kw = {"rng": np.random.default_rng(0), "scene": scene, "noise": False, "visible": False}
    a = render_frame(sensor, np.array([0.0, 0.0, 2.0]), 0.12, **kw).astype(float)
    b = render_frame(sensor, np.array([0.0, 0.0, 2.0]), 0.12, gain=1.2, **kw).astype(float)
    ok = a < 200
    np.testing.assert_allclose(b[ok], a[ok] * 1.2, atol=1.0)


def test_occluder_hides_part_of_the_ball_and_distractors_are_other_balls(lab_rig: Rig) -> None:
    import cv2

    from ballcal.capture import BoxProp

    sensor = _pinhole(lab_rig.sensor("rgb"))
    c_ref = np.array([0.0, 0.0, 2.6])
    kw = {"rng": np.random.default_rng(0), "noise": False}
    plain = Scene.for_rig(lab_rig, clutter="none", seed=1)
    poled = Scene.for_rig(lab_rig, clutter="none", seed=1)
    # a thin vertical pole at 1.25 m covering x in [0.02, 0.06] m
    poled.boxes.append(BoxProp((0.02, -3.0, 1.245), (0.06, 3.0, 1.255), (0.3, 0.3, 0.3)))

    def seen(scene: Scene) -> np.ndarray:
        return _changed(
            render_frame(sensor, c_ref, 0.12, scene=scene, **kw),
            render_frame(sensor, c_ref, 0.12, scene=scene, visible=False, **kw),
        )

    a, b = seen(plain), seen(poled)
    fx, cx = sensor.camera_matrix[0, 0], sensor.camera_matrix[0, 2]
    u0, u1 = cx + fx * 0.02 / 1.245, cx + fx * 0.06 / 1.255  # pole's projected edges
    cols = np.arange(sensor.width_px)
    hidden = (cols > u0 + 1) & (cols < u1 - 1)
    clear = (cols < u0 - 2) | (cols > u1 + 2)
    assert a[:, hidden].sum() > 100 and b[:, hidden].sum() == 0
    np.testing.assert_array_equal(a[:, clear], b[:, clear])
    # the occluders option puts poles between the rig and the working volume
    auto = Scene.for_rig(lab_rig, clutter="none", occluders=2, working_centre_ref_m=c_ref)
    assert len(auto.boxes) == 2 and all(0.3 < bx.lo_m[2] < c_ref[2] for bx in auto.boxes)

    busy = Scene.for_rig(lab_rig, clutter="none", seed=1, distractors=3)
    img = render_frame(lab_rig.sensor("rgb"), c_ref, 0.12, scene=busy, visible=False, **kw)
    checked = 0
    for sph in busy.spheres:
        uv, _ = cv2.projectPoints(
            np.array([sph.centre_m]), np.zeros(3), np.zeros(3), sensor.camera_matrix, None
        )
        u, v = np.round(uv.ravel()).astype(int)
        if 0 <= u < sensor.width_px and 0 <= v < sensor.height_px:
            px = img[v, u].astype(float) / 255
            # the distractor's own hue (its colour times the shading), not the ball's orange
            assert np.argmax(px) == np.argmax(sph.colour)
            checked += 1
    assert checked >= 1
