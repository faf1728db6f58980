"""Coarse candidates (Hough + filled-disc filter) against simulator ground truth, and the
training renderer ``detect.synth`` (shaded balls, other balls, room-like backgrounds)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ballcal import capture
from ballcal.detect import detect_frame
from ballcal.detect.coarse import (
    Circle,
    blob_candidates,
    coarse_candidates,
    depth_disc_candidates,
    intensity_u8,
)
from ballcal.detect.refine import fit_circle
from ballcal.detect.synth import coverage, render_frame, silhouette_points_px
from ballcal.schemas import Rig, SensorSpec

R = 0.12  # lab4 ball radius, metres
HINT = (255, 110, 0)


def seeded_frames(
    s: SensorSpec, n: int, seed: int, z_range: tuple[float, float] = (0.9, 5.5)
) -> list[tuple[np.ndarray, tuple[float, float, float]]]:
    """``n`` simulator frames (moderate clutter) with the whole ball in view, at a
    log-uniform range, and the ball's exact image circle (cx, cy, r) px."""
    rng = np.random.default_rng(seed)
    k = s.camera_matrix
    out = []
    while len(out) < n:
        z = float(np.exp(rng.uniform(np.log(z_range[0]), np.log(z_range[1]))))
        u, v = rng.uniform(0, s.width_px), rng.uniform(0, s.height_px)
        ray = np.array([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], 1.0])
        c = z * ray / np.linalg.norm(ray)
        pts = silhouette_points_px(s, c, R, 48)
        if not (
            np.all(np.isfinite(pts))
            and pts.min() > 4
            and pts[:, 0].max() < s.width_px - 5
            and pts[:, 1].max() < s.height_px - 5
        ):
            continue
        img = capture.render_frame(s, c, R, rng=rng, clutter="moderate")
        out.append((img, fit_circle(pts)))
    return out


def on_ball(c: Circle, truth: tuple[float, float, float]) -> bool:
    """Centre within 0.5 r and radius within 30 % of the true circle."""
    cx, cy, r = truth
    return math.hypot(c.cx - cx, c.cy - cy) < 0.5 * r and abs(c.r - r) < 0.3 * r


# measured on these seeded sets (30 frames, 0.9-5.5 m, moderate clutter): rgb with the
# colour hint 30/30, mono (grey ball, grey walls: half the rim often has no contrast)
# 25/30, ir 29/30
COARSE_MIN = {"rgb": 28, "mono": 20, "ir": 26}


@pytest.mark.parametrize("name", ["rgb", "mono", "ir"])
def test_coarse_candidates_hold_the_ball(lab_rig: Rig, name: str) -> None:
    s = lab_rig.sensor(name)
    hint = HINT if name == "rgb" else None
    found = 0
    for img, truth in seeded_frames(s, 30, seed=3):
        cands = coarse_candidates(s, intensity_u8(s, img, hint), R, polarity=1 if hint else 0)
        assert len(cands) <= 9
        found += any(on_ball(c, truth) for c in cands)
    assert found >= COARSE_MIN[name], found


def test_blob_filter_prefers_a_filled_disc_to_rings() -> None:
    """A centre-surround response: the filled disc ranks first, rings of the same size and
    contrast (Hough circles to an edge detector) respond at most half as much (their
    inside is the background)."""
    import cv2

    img = np.full((240, 320), 90, np.uint8)
    for x in (60, 260):
        cv2.circle(img, (x, 60), 20, 200, 3, cv2.LINE_AA)
    cv2.circle(img, (160, 170), 20, 200, -1, cv2.LINE_AA)
    cands, _ = blob_candidates(img, 10.0, 40.0, max_candidates=4)
    assert cands and on_ball(cands[0], (160.0, 170.0, 20.0)), cands
    assert all(c.score <= 0.6 * cands[0].score for c in cands[1:]), cands


def depth_frames_at(
    s: SensorSpec, dist_m: float, n: int, seed: int
) -> list[tuple[np.ndarray, tuple[float, float, float]]]:
    """``n`` simulator depth frames (moderate clutter) of the ball at range ``dist_m``,
    whole in view and nowhere behind the room (floor, walls), and its image circle."""
    scene = capture.Scene.default(clutter="moderate")
    z_bg = scene.background(s).z_m
    rng = np.random.default_rng(seed)
    k = s.camera_matrix
    out = []
    while len(out) < n:
        u, v = rng.uniform(0, s.width_px), rng.uniform(0, s.height_px)
        ray = np.array([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], 1.0])
        c = dist_m * ray / np.linalg.norm(ray)
        pts = silhouette_points_px(s, c, R, 48)
        lay = capture.ball_layer(s, c, R)
        if lay is None or not (
            np.all(np.isfinite(pts))
            and pts.min() > 4
            and pts[:, 0].max() < s.width_px - 5
            and pts[:, 1].max() < s.height_px - 5
        ):
            continue
        h, w = lay.shape
        if np.any((lay.coverage > 0) & (lay.z_m >= z_bg[lay.y0 : lay.y0 + h, lay.x0 : lay.x0 + w])):
            continue
        out.append((capture.render_frame(s, c, R, rng=rng, scene=scene), fit_circle(pts)))
    return out


def test_depth_disc_candidates_find_the_ball_at_4m(lab_rig: Rig) -> None:
    """At 4 m (16 px, the floor or clutter ~0.2-1 m behind the ball) the nearness image's
    Hough and centre-surround candidates missed 5 of 40 bench frames; the metric disc test
    (constant depth, radius f R / z, nearer on all four sides) finds the ball in all
    (measured here: 24/24 disc candidates, 24/24 in the first three merged candidates).
    Ball-less frames give no accepted detection."""
    from ballcal.detect.geometry import radius_range_px

    s = lab_rig.sensor("depth")
    r_range, far_m = radius_range_px(s, R), s.working_range_m[1] * 1.25
    found = first = 0
    for img, truth in depth_frames_at(s, 4.0, 24, seed=5):
        gray = intensity_u8(s, img, None)
        f_px = float(s.camera_matrix[0, 0])
        disc, _ = depth_disc_candidates(gray, f_px, R, *r_range, far_m, max_candidates=3)
        found += any(on_ball(c, truth) for c in disc)
        first += any(on_ball(c, truth) for c in coarse_candidates(s, gray, R)[:3])
    print("MEAS", found, first)
    assert found >= 20, found
    assert first >= 20, first
    scene = capture.Scene.default(clutter="moderate")
    rng = np.random.default_rng(6)
    for i in range(8):
        img = capture.render_frame(s, [0.0, 0.0, 2.0], R, rng=rng, scene=scene, visible=False)
        assert not detect_frame(s, img, R, detector="hough", seed=i).detected


def test_synth_shading_other_balls_and_texture(lab_rig: Rig) -> None:
    s = lab_rig.sensor("mono")
    c = np.array([0.0, 0.0, 2.0])
    cov, (x0, y0, x1, y1) = coverage(s, c, R, 2)
    inside = cov > 0.99
    # flat: the default renders a disc of the ball's grey
    flat = render_frame(s, c, R, rng=np.random.default_rng(0), noise=0, supersample=2)
    grey = round(0.299 * 255 + 0.587 * 110)
    assert np.all(np.abs(flat[y0:y1, x0:x1][inside].astype(int) - grey) <= 1)
    # lit from above (-y in the optical frame): the top half brighter than the bottom
    lit = render_frame(
        s,
        c,
        R,
        rng=np.random.default_rng(0),
        noise=0,
        supersample=2,
        light=(0, -1, -1),
        ambient=0.2,
    )
    sub = lit[y0:y1, x0:x1].astype(float)
    rows = np.arange(y1 - y0)[:, None] + y0
    cy = s.camera_matrix[1, 2]
    top = sub[inside & (rows < cy - 5)].mean()
    bottom = sub[inside & (rows > cy + 5)].mean()
    assert top > bottom + 30, (top, bottom)
    assert sub[inside].max() <= grey + 1  # Lambertian, no highlight asked for
    # another ball, nearer, drawn over the background
    other = np.array([0.5, 0.0, 1.5])
    two = render_frame(
        s, c, R, rng=np.random.default_rng(0), noise=0, spheres=[(other, 0.1, (0, 0, 255))]
    )
    cx, cy2, _ = fit_circle(silhouette_points_px(s, other, 0.1, 48))
    assert abs(int(two[round(cy2), round(cx)]) - round(0.114 * 255)) <= 1
    # a room-like background changes the background, not the ball
    room = render_frame(s, c, R, rng=np.random.default_rng(0), noise=0, supersample=2, texture=30.0)
    assert np.all(np.abs(room[y0:y1, x0:x1][inside].astype(int) - grey) <= 1)
    assert np.std(room.astype(float)) > np.std(flat.astype(float))


def test_training_targets_and_ignore_regions() -> None:
    """detect.train's crop targets (no torch needed): a ball inside the crop is a
    heatmap peak with its offset and radius; a ball cut by the crop or marked ``ignore``
    is neither positive nor negative (zero weight on the negative term)."""
    from ballcal.detect.train import STRIDE, Sample, crop_targets

    gray = np.full((240, 320), 100, np.uint8)
    s = Sample(gray, circles=[(60.0, 60.0, 10.0)], ignore=[(250.0, 200.0, 12.0)])
    rng = np.random.default_rng(0)
    seen_peak = seen_ignore = False
    for _ in range(40):
        _, t = crop_targets(s, rng, 128)
        assert t.shape == (6, 128 // STRIDE, 128 // STRIDE)
        peaks = np.argwhere(t[4] > 0)
        if len(peaks):
            iy, ix = peaks[0]
            assert t[0, iy, ix] == 1.0 and abs(t[3, iy, ix] - 10.0 / STRIDE) < 1e-6
            assert 0.0 <= t[1, iy, ix] < 1.0 and 0.0 <= t[2, iy, ix] < 1.0
            seen_peak = True
        assert np.all(t[5][t[4] > 0] == 1.0)
        seen_ignore |= bool((t[5] == 0).any())
    assert seen_peak and seen_ignore
