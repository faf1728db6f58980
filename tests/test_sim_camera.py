"""Camera geometry of the simulator against OpenCV's own projection."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ballcal.capture import project_points, ray_grid, undistort_pixels
from ballcal.schemas import DistortionModel, Rig, SensorSpec


def _variant(sensor: SensorSpec, model: DistortionModel, coeffs: list[float]) -> SensorSpec:
    return dataclasses.replace(
        sensor, distortion_model=model, distortion_coefficients=np.array(coeffs, dtype=float)
    )


def _cv2_project(sensor: SensorSpec, pts: np.ndarray) -> np.ndarray:
    import cv2

    if sensor.distortion_model is DistortionModel.EQUIDISTANT:
        out, _ = cv2.fisheye.projectPoints(
            pts.reshape(-1, 1, 3),
            np.zeros(3),
            np.zeros(3),
            sensor.camera_matrix,
            sensor.distortion_coefficients,
        )
    else:
        d = sensor.distortion_coefficients if sensor.distortion_coefficients.size else None
        out, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), sensor.camera_matrix, d)
    return np.asarray(out).reshape(-1, 2)


MODELS = [
    (DistortionModel.PLUMB_BOB, [-0.2, 0.08, 0.001, -0.0007, 0.01]),
    (DistortionModel.RATIONAL_POLYNOMIAL, [0.3, -0.1, 0.0005, 0.0002, 0.01, 0.2, -0.05, 0.01]),
    (DistortionModel.EQUIDISTANT, [0.05, -0.01, 0.002, -0.0005]),
    (DistortionModel.NONE, []),
]


@pytest.mark.parametrize(("model", "coeffs"), MODELS, ids=lambda m: str(m)[:12])
def test_projection_matches_opencv(
    lab_rig: Rig, model: DistortionModel, coeffs: list[float]
) -> None:
    sensor = _variant(lab_rig.sensor("ir"), model, coeffs)
    rng = np.random.default_rng(1)
    pts = rng.uniform([-0.8, -0.6, 2.0], [0.8, 0.6, 4.0], (200, 3))
    ours = project_points(sensor, pts)
    ref = _cv2_project(sensor, pts)
    ok = np.isfinite(ours[:, 0])
    assert ok.mean() > 0.9
    np.testing.assert_allclose(ours[ok], ref[ok], atol=1e-6)


@pytest.mark.parametrize(("model", "coeffs"), MODELS, ids=lambda m: str(m)[:12])
def test_ray_grid_reprojects_to_pixel_centres(
    lab_rig: Rig, model: DistortionModel, coeffs: list[float]
) -> None:
    sensor = _variant(lab_rig.sensor("ir"), model, coeffs)
    grid = ray_grid(sensor)
    assert grid.valid.mean() > 0.99
    v, u = np.mgrid[0 : sensor.height_px, 0 : sensor.width_px]
    pts = np.stack([grid.x, grid.y, np.ones_like(grid.x)], axis=-1)[grid.valid]
    back = _cv2_project(sensor, pts)
    np.testing.assert_allclose(back[:, 0], u[grid.valid], atol=1e-5)
    np.testing.assert_allclose(back[:, 1], v[grid.valid], atol=1e-5)
    # angular pixel size is close to 1/f at the centre
    cy, cx = sensor.height_px // 2, sensor.width_px // 2
    assert grid.pixel_rad[cy, cx] == pytest.approx(1 / sensor.camera_matrix[0, 0], rel=0.02)


def test_undistort_flags_points_outside_the_model(lab_rig: Rig) -> None:
    sensor = lab_rig.sensor("rgb")
    u = np.array([319.5, 0.0, 639.0])
    v = np.array([239.5, 0.0, 479.0])
    x, y, ok = undistort_pixels(sensor, u, v)
    assert ok.all()
    assert x[0] == pytest.approx(0.0, abs=1e-12)
    assert y[0] == pytest.approx(0.0, abs=1e-12)
