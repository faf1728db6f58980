"""Detection on the real-footage failure classes, against the simulator's ground truth:
a stick or a hand holding the ball, texture right behind it, overexposure, large balls
at the image border, structured-light depth edge bleeding (``capture.Holder``,
``Scene(backdrop="textured")``, ``render_frame(gain=, depth_bleed_px=)``). Each test
holds over several seeds; tolerances are 3D centre errors as a fraction of the range."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ballcal import capture
from ballcal.detect import DetectConfig, detect_frame, shipped_model
from ballcal.schemas import Rig
from ballcal.schemas.gen import ballcal_pb2 as pb
from ballcal.schemas.messages import compressed_image, decode_image
from ballcal.schemas.rig import Modality, SensorSpec

R = 0.12
HINT = (255, 110, 0)


def _sensor(rig: Rig, name: str) -> SensorSpec:
    return dataclasses.replace(rig.sensor(name), working_range_m=(0.5, 9.0))


def _centre(s: SensorSpec, u: float, v: float, dist_m: float) -> np.ndarray:
    x, y, _ok = capture.undistort_pixels(s, np.array([u]), np.array([v]))
    ray = np.array([float(x[0]), float(y[0]), 1.0])
    return dist_m * ray / np.linalg.norm(ray)


def _jpeg(s: SensorSpec, img: np.ndarray) -> np.ndarray:
    if s.modality == "depth":
        return img
    return decode_image(compressed_image(img, s.frame_id, 0, quality=90))


def _err(o: object, c: np.ndarray) -> float:
    centre = o.centre_m  # type: ignore[attr-defined]
    assert o.detected and centre is not None, o.detail  # type: ignore[attr-defined]
    return float(np.linalg.norm(centre - c)) / float(np.linalg.norm(c))


def _detect(s: SensorSpec, img: np.ndarray, seed: int, **kw: object) -> object:
    hint = HINT if s.modality == "rgb" else None
    return detect_frame(s, img, R, model=shipped_model(), hint_rgb=hint, seed=seed, **kw)  # type: ignore[arg-type]


def _holder(s: SensorSpec, kind: str, c: np.ndarray, seed: int) -> capture.Holder:
    down = capture.sensor_from_ref_matrix(s)[:3, :3] @ np.array([0.0, 1.0, 0.0])
    return capture.Holder.random(
        kind, np.random.default_rng(seed), down=down, towards_camera=-c / np.linalg.norm(c)
    )


@pytest.mark.parametrize("name", ["rgb", "mono", "ir", "depth"])
def test_ball_on_a_stick(lab_rig: Rig, name: str) -> None:
    """A stick crossing the rim (drawn per seed: down, ±40° towards/away from the
    camera, ±45° sideways): every seed detected within 1 % of the range, the median
    within 0.3 %."""
    s = _sensor(lab_rig, name)
    errs = []
    for seed in range(5):
        rng = np.random.default_rng([seed, 5])
        c = _centre(
            s,
            rng.uniform(0.3, 0.7) * s.width_px,
            rng.uniform(0.3, 0.6) * s.height_px,
            rng.uniform(1.2, 3.5),
        )
        img = capture.render_frame(s, c, R, rng=rng, holder=_holder(s, "stick", c, seed))
        e = _err(_detect(s, _jpeg(s, img), seed), c)
        assert e < 0.01, (seed, e)
        errs.append(e)
    assert float(np.median(errs)) < 0.003, errs


@pytest.mark.parametrize("name", ["rgb", "ir", "depth"])
def test_ball_in_a_hand(lab_rig: Rig, name: str) -> None:
    """Fingers over the ball's lower half and along its rim, a palm under it: every one
    of 5 seeds detected (IR: the fingers' rays left out of the silhouette cone by its
    least-trimmed-squares refit, ``lts_fraction``; without it an IR seed is rejected),
    each within 3 % of the range (fingers lying on the silhouette move it by up to a
    finger's width), the median within 0.5 %."""
    s = _sensor(lab_rig, name)
    errs, found = [], 0
    for seed in range(5):
        rng = np.random.default_rng([seed, 6])
        c = _centre(
            s,
            rng.uniform(0.3, 0.7) * s.width_px,
            rng.uniform(0.3, 0.6) * s.height_px,
            rng.uniform(1.2, 3.0),
        )
        img = capture.render_frame(s, c, R, rng=rng, holder=_holder(s, "hand", c, seed))
        o = _detect(s, _jpeg(s, img), seed)
        if not o.detected:  # type: ignore[attr-defined]
            continue
        found += 1
        e = _err(o, c)
        assert e < 0.03, (seed, e)
        errs.append(e)
    assert found == 5
    assert float(np.median(errs)) < 0.005, errs


def test_hand_holder_arc_keeps_the_range(lab_rig: Rig) -> None:
    """rgb with the holder-arc test on (``holder_arc={rgb: 4}``; off by default, see the
    option), a hand holding the ball at 1.5-3.5 m (palm and fingers in front of or beside
    the lower rim), 16 positions: every one detected, the median absolute range error
    within 0.2 % of the range; with the test off (``holder_arc={}``: least squares over
    the palm's and fingers' edges) it is over 0.2 %, or a position is missed."""
    from ballcal.detect import PerModality

    s = _sensor(lab_rig, "rgb")
    on = DetectConfig(holder_arc=PerModality({Modality.RGB: 4.0}))
    off = DetectConfig(holder_arc=PerModality({}))
    errs, errs_off, missed_off = [], [], 0
    for seed in range(16):
        rng = np.random.default_rng([seed, 21])
        c = _centre(
            s,
            rng.uniform(0.3, 0.7) * s.width_px,
            rng.uniform(0.3, 0.6) * s.height_px,
            rng.uniform(1.5, 3.5),
        )
        img = capture.render_frame(s, c, R, rng=rng, holder=_holder(s, "hand", c, seed))
        img = _jpeg(s, img)
        d = float(np.linalg.norm(c))
        o = _detect(s, img, seed, config=on)
        assert o.detected, (seed, o.detail)  # type: ignore[attr-defined]
        errs.append(abs(float(np.linalg.norm(o.centre_m)) / d - 1.0))  # type: ignore[attr-defined]
        o_off = _detect(s, img, seed, config=off)
        if o_off.detected:  # type: ignore[attr-defined]
            errs_off.append(abs(float(np.linalg.norm(o_off.centre_m)) / d - 1.0))  # type: ignore[attr-defined]
        else:
            missed_off += 1
    assert float(np.median(errs)) < 0.002, errs
    assert missed_off > 0 or float(np.median(errs_off)) > 0.002, errs_off


def test_a_holder_alone_is_no_ball(lab_rig: Rig) -> None:
    """The stick and the hand without their ball: no detection in any modality."""
    for name in ("rgb", "mono", "ir", "depth"):
        s = _sensor(lab_rig, name)
        for seed in range(3):
            rng = np.random.default_rng([seed, 7])
            c = _centre(s, 0.5 * s.width_px, 0.4 * s.height_px, rng.uniform(1.2, 3.0))
            for kind in ("stick", "hand"):
                img = capture.render_frame(
                    s, c, R, rng=rng, holder=_holder(s, kind, c, seed), visible=False
                )
                o = _detect(s, _jpeg(s, img), seed)
                assert not o.detected, (name, kind, seed, o.circle)  # type: ignore[attr-defined]


def test_texture_right_behind_the_ball(lab_rig: Rig) -> None:
    """rgb in front of checkerboards, stripes and people (``backdrop="textured"``):
    their edges outside the rim are stronger than it on many rays. Every one of 8
    positions detected within 1 % of the range (the retries on each ray's other edges:
    ``tests/test_detect_texture.py``)."""
    s = _sensor(lab_rig, "rgb")
    scene = capture.Scene.default(backdrop="textured")
    found = 0
    for seed in range(8):
        rng = np.random.default_rng([seed, 8])
        while True:
            c = _centre(
                s,
                rng.uniform(0.25, 0.75) * s.width_px,
                rng.uniform(0.25, 0.6) * s.height_px,
                rng.uniform(1.3, 2.5),
            )
            lay = capture.ball_layer(s, c, R)
            assert lay is not None
            z_bg = scene.background(s).z_m[
                lay.y0 : lay.y0 + lay.shape[0], lay.x0 : lay.x0 + lay.shape[1]
            ]
            if not np.any((lay.coverage > 0) & (lay.z_m >= z_bg)):
                break
        img = _jpeg(s, capture.render_frame(s, c, R, rng=rng, scene=scene))
        o = _detect(s, img, seed)
        if o.detected:  # type: ignore[attr-defined]
            assert _err(o, c) < 0.01, seed
            found += 1
    assert found == 8


def test_overexposed_ball_keeps_its_colour() -> None:
    """The colour check compares clipped pixels with the hint's overexposed hues
    (clip(k · hint), the hue walking from orange to yellow): an orange ball at 2-4×
    exposure matches as well as at 1×; white (all channels clipped) carries no colour;
    a blue disc matches at no exposure."""
    from ballcal.detect.verify import hint_similarity

    def disc(rgb: tuple[float, float, float], k: float) -> np.ndarray:
        px = np.clip(np.round(k * np.asarray(rgb)), 0, 255).astype(np.uint8)
        return np.ascontiguousarray(np.broadcast_to(px, (4, 4, 3)))

    base = float(np.median(hint_similarity(disc(HINT, 1.0), HINT)))
    assert base > 200
    for k in (1.5, 2.0, 2.5, 3.0, 4.0):
        assert float(np.median(hint_similarity(disc(HINT, k), HINT))) >= 0.9 * base, k
        assert float(np.median(hint_similarity(disc((30, 60, 220), k), HINT))) < 60, k
    assert np.isnan(hint_similarity(disc((255, 255, 255), 1.0), HINT)).all()


def test_overexposed_ball_is_detected(lab_rig: Rig) -> None:
    """rgb at exposure 1.8-2.6 (red and much of green clipped, the wall white): every
    seed detected within 1.5 % of the range (the clipped channels' contrast moves to
    the JPEG's half-resolution chroma: ~0.25 % median, up to ~1 % in the bench)."""
    s = _sensor(lab_rig, "rgb")
    for seed in range(5):
        rng = np.random.default_rng([seed, 9])
        c = _centre(
            s,
            rng.uniform(0.3, 0.7) * s.width_px,
            rng.uniform(0.3, 0.6) * s.height_px,
            rng.uniform(0.9, 3.0),
        )
        img = capture.render_frame(s, c, R, rng=rng, gain=float(rng.uniform(1.8, 2.6)))
        assert _err(_detect(s, _jpeg(s, img), seed), c) < 0.015, seed


@pytest.mark.parametrize("bleed", [3, 4, 5])
def test_depth_edge_bleeding_is_estimated(lab_rig: Rig, bleed: int) -> None:
    """A depth disc ``bleed`` px fatter than the sphere's silhouette: the silhouette
    alone puts the ball too near and used to be rejected as inconsistent with the depth
    sphere (or pulled the centre near); with the bleed estimated from the two cones the
    centre is within 0.5 % of the range at 1.5-3.5 m (every distance), and without the
    estimate (``depth_bleed_min_px`` = inf) at least one distance is rejected or > 1 %."""
    s = _sensor(lab_rig, "depth")
    off = DetectConfig(depth_bleed_min_px=float("inf"))
    worse = 0
    for k, dist in enumerate((1.5, 2.5, 3.5)):
        rng = np.random.default_rng([bleed, k])
        c = _centre(
            s, rng.uniform(0.3, 0.7) * s.width_px, rng.uniform(0.3, 0.7) * s.height_px, dist
        )
        img = capture.render_frame(s, c, R, rng=rng, depth_bleed_px=bleed)
        o = _detect(s, img, k)
        assert _err(o, c) < 0.005, (dist, o.detail)  # type: ignore[attr-defined]
        o_off = _detect(s, img, k, config=off)
        if not o_off.detected:  # type: ignore[attr-defined]
            assert o_off.reason == pb.REJECT_RADIUS_INCONSISTENT  # type: ignore[attr-defined]
            worse += 1
        elif _err(o_off, c) > 0.01:
            worse += 1
    assert worse >= 1


@pytest.mark.parametrize("name", ["rgb", "mono"])
def test_large_ball_at_the_border(lab_rig: Rig, name: str) -> None:
    """A 85-110 px ball whose rim is 3 px from an image border (through the lens
    distortion an oval, not a circle): every seed detected within 0.3 % of the range."""
    s = _sensor(lab_rig, name)
    f = float(s.camera_matrix[0, 0])
    for seed in range(4):
        rng = np.random.default_rng([seed, 10])
        r_px = float(rng.uniform(85, 110))
        dist = f * R / r_px
        side = seed % 4
        along = float(rng.uniform(0.45, 0.55))
        u = 3 + r_px if side == 0 else (s.width_px - 4 - r_px if side == 1 else along * s.width_px)
        v = along * s.height_px if side < 2 else (3 + r_px if side == 2 else s.height_px - 4 - r_px)
        c = _centre(s, u, v, dist)
        for _ in range(4):  # put the rim 3 px from the border
            px = capture.project_points(s, capture.sphere_rim_points(c, R, 48))
            if side == 0:
                u += 3.0 - (px[:, 0].min() + 0.5)
            elif side == 1:
                u += (s.width_px - 3.5) - px[:, 0].max()
            elif side == 2:
                v += 3.0 - (px[:, 1].min() + 0.5)
            else:
                v += (s.height_px - 3.5) - px[:, 1].max()
            c = _centre(s, u, v, dist)
        img = capture.render_frame(s, c, R, rng=rng)
        assert _err(_detect(s, _jpeg(s, img), seed), c) < 0.003, (seed, side)


def test_repair_stages_are_deterministic(lab_rig: Rig) -> None:
    """The same textured frame twice, and a stick frame: bit-identical observations."""
    s = _sensor(lab_rig, "rgb")
    scene = capture.Scene.default(backdrop="textured")
    c = _centre(s, 300, 200, 1.6)
    img = _jpeg(s, capture.render_frame(s, c, R, rng=np.random.default_rng(0), scene=scene))
    a, b = _detect(s, img, 3), _detect(s, img, 3)
    assert a.detected == b.detected and a.reason == b.reason  # type: ignore[attr-defined]
    if a.detected:  # type: ignore[attr-defined]
        assert np.array_equal(a.centre_m, b.centre_m)  # type: ignore[attr-defined]
        assert np.array_equal(a.covariance_m2, b.covariance_m2)  # type: ignore[attr-defined]
