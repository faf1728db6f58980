"""Depth beyond the range where its noise exceeds the ball's relief: a sphere fit that
does not explain the depth pixels better than a plane is rejected (``flat_depth``,
``depth_min_curvature_sigmas``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ballcal import capture
from ballcal.detect import DetectConfig, detect_frame, reason_name, shipped_model
from ballcal.schemas import Rig

R = 0.12  # lab4 ball radius, metres


def _far_depth(lab_rig: Rig) -> object:
    """lab4's depth camera with its working range widened to 9 m: the default room's back
    wall (8.9 m, depth noise ~15 cm) is in range."""
    return dataclasses.replace(lab_rig.sensor("depth"), working_range_m=(0.5, 9.0))


def test_no_ball_found_in_the_noise_of_a_far_wall(lab_rig: Rig) -> None:
    """16 ball-less frames of the default room: no detection (a disc of the far wall's
    noisy depth fits a 12 cm sphere as well as a plane); with the test off, some frame
    has one, at the wall's distance."""
    s = _far_depth(lab_rig)
    model = shipped_model()
    off = DetectConfig(depth_min_curvature_sigmas=0.0)
    found, found_off = [], []
    for seed in range(16):
        img = capture.render_frame(
            s, np.array([0.0, 0.0, 3.0]), R, rng=np.random.default_rng(seed), visible=False
        )
        o = detect_frame(s, img, R, detector="auto", model=model, seed=seed)
        found += [seed] if o.detected else []
        o_off = detect_frame(s, img, R, detector="auto", model=model, seed=seed, config=off)
        if o_off.detected and o_off.centre_m is not None:
            found_off.append(float(o_off.centre_m[2]))
    assert found == []
    assert found_off and min(found_off) > 8.0, found_off


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_balls_keep_their_depth_fit(lab_rig: Rig, seed: int) -> None:
    """Balls at 1-5 m (the depth camera's working range), anywhere in the middle of the
    image: each detected within 1 % of its range, none rejected by the plane test."""
    s = _far_depth(lab_rig)
    rng = np.random.default_rng([seed, 21])
    k = s.camera_matrix  # type: ignore[attr-defined]
    for i in range(6):
        u = rng.uniform(0.25, 0.75) * s.width_px  # type: ignore[attr-defined]
        v = rng.uniform(0.25, 0.75) * s.height_px  # type: ignore[attr-defined]
        ray = np.array([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], 1.0])
        c = rng.uniform(1.0, 5.0) * ray / np.linalg.norm(ray)
        img = capture.render_frame(s, c, R, rng=rng)
        o = detect_frame(s, img, R, detector="hough", seed=i)
        assert o.detected and o.centre_m is not None, (i, reason_name(o.reason), o.detail)
        assert np.linalg.norm(o.centre_m - c) < 0.01 * np.linalg.norm(c), (i, o.centre_m, c)
