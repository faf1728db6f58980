"""Texture right behind the ball (``Scene(backdrop="textured")``: checkerboards, stripes,
people), against the simulator's ground truth: the mechanisms that lost or misplaced
balls there (docs/detection.md, *What limits the rows below target*), each at the ball
positions of the real-footage bench where it acted, over 3 noise draws each.

The positions are where ``bench/detect_accuracy.py --classes textured`` missed the ball
or misplaced it; the expected answers are the rendered ball's, not the detector's."""

from __future__ import annotations

import dataclasses
from functools import cache

import numpy as np
import pytest

from ballcal import capture
from ballcal.detect import detect_frame, shipped_model
from ballcal.detect.coarse import Circle
from ballcal.detect.config import DetectConfig
from ballcal.detect.context import Fit
from ballcal.detect.frame import frame_context, refine_candidate
from ballcal.detect.refine import fit_circle
from ballcal.detect.silhouette import FirstPass, Window, first_pass, window
from ballcal.schemas import Rig
from ballcal.schemas.messages import compressed_image, decode_image
from ballcal.schemas.rig import SensorSpec

R = 0.12
HINT = (255, 110, 0)
DRAWS = 3


@cache
def _scene() -> capture.Scene:
    return capture.Scene.default(backdrop="textured")


def _sensor(rig: Rig, name: str) -> SensorSpec:
    return dataclasses.replace(rig.sensor(name), working_range_m=(0.5, 9.0))


def _frame(s: SensorSpec, c: list[float] | None, draw: int) -> np.ndarray:
    """A JPEG q90 frame of the textured scene, the ball at ``c`` (None: no ball)."""
    centre = np.zeros(3) + 2.0 if c is None else np.asarray(c)
    img = capture.render_frame(
        s, centre, R, rng=np.random.default_rng([draw, 20]), scene=_scene(), visible=c is not None
    )
    return decode_image(compressed_image(img, s.frame_id, 0, quality=90))


def _true_circle(s: SensorSpec, c: list[float]) -> tuple[float, float, float]:
    return fit_circle(capture.project_points(s, capture.sphere_rim_points(np.asarray(c), R, 180)))


def _detect(s: SensorSpec, img: np.ndarray, draw: int) -> object:
    hint = HINT if s.modality == "rgb" else None
    return detect_frame(s, img, R, model=shipped_model(), hint_rgb=hint, seed=draw)


def _errors(s: SensorSpec, positions: list[list[float]]) -> list[float]:
    """3D centre error / range of each position and draw (inf: not detected)."""
    out = []
    for c in positions:
        for draw in range(DRAWS):
            o = _detect(s, _frame(s, c, draw), draw)
            centre = o.centre_m  # type: ignore[attr-defined]
            if not o.detected or centre is None:  # type: ignore[attr-defined]
                out.append(np.inf)
                continue
            out.append(float(np.linalg.norm(centre - np.asarray(c)) / np.linalg.norm(c)))
    return out


# large balls (47-70 px, 1.0-1.9 m) with checker or stripe edges stronger than the rim
# on most rays 1-8 px outside it: every ray's strongest and second-strongest edges are
# the texture's, its innermost significant one the rim
TEXTURE_OUTSIDE = {
    "mono": [[-0.0797, 0.2863, 1.3117], [-0.2252, 0.0065, 1.0807]],
    "rgb": [[0.1023, -0.0409, 1.0478], [0.3426, 0.0689, 1.8988]],
}


@pytest.mark.parametrize("name", ["mono", "rgb"])
def test_two_peak_retry_takes_the_innermost_edge(lab_rig: Rig, name: str) -> None:
    """The model's candidate on a ball whose rim is weaker than the texture right
    outside it (its rays' cone fails ``rim_fraction``) is detected by the retries, the
    last of which may take each ray's innermost significant edge
    (``detect.silhouette.INNER_EDGE_SHARE``, repair ``inner_peak``): every position and
    draw within 0.5 % of the range; without the retries (``two_peak_retry=False``) at
    least a quarter of them is missed."""
    s = _sensor(lab_rig, name)
    errs = _errors(s, TEXTURE_OUTSIDE[name])
    assert max(errs) < 0.005, errs
    missed = 0
    for c in TEXTURE_OUTSIDE[name]:
        for draw in range(DRAWS):
            hint = HINT if s.modality == "rgb" else None
            o = detect_frame(
                s,
                _frame(s, c, draw),
                R,
                model=shipped_model(),
                hint_rgb=hint,
                seed=draw,
                config=DetectConfig(two_peak_retry=False),
            )
            missed += int(not o.detected)
    assert missed >= 0.25 * len(TEXTURE_OUTSIDE[name]) * DRAWS, missed


# balls at 2.3-3.8 m whose fitted silhouette took stripe edges 1.5-3 px outside the rim
# on part of it (the range 5-8 % short, or another object's)
RIM_INSIDE_FIT = [[-1.0691, -0.3167, 3.8046], [1.0268, 0.0608, 2.3342]]


def test_inner_rim_repair_keeps_the_rim(lab_rig: Rig) -> None:
    """mono: a fit whose inliers have an edge as strong 1.25-5 px inside them (the rim,
    the fit being the texture outside it) is refined on each ray's innermost edge
    (repair ``inner_rim``): every draw detected within 5 % of the range, the median
    within 0.5 % (without the repair a draw is 5-8 % off or on another object)."""
    s = _sensor(lab_rig, "mono")
    errs = _errors(s, RIM_INSIDE_FIT)
    assert max(errs) < 0.05, errs
    assert float(np.median(errs)) < 0.005, errs


# the model did not propose these balls (3.0-3.7 m against checkerboards); the disc
# filter's circle (its radius quantised: about 1.1-1.3 x the ball's) is on the ball
MODEL_MISSED = [
    [0.704, 0.0061, 3.1505],
    [-1.1442, 0.04, 3.6694],
    [0.7581, 0.1443, 2.9472],
    [0.9019, 0.0308, 3.486],
]


def test_first_pass_on_the_innermost_edges(lab_rig: Rig) -> None:
    """rgb: a disc-filter circle on a ball whose rays' strongest edges are the texture's
    (no circle through them, nor through their second edges): the first pass finds the
    ball's circle through each ray's innermost significant edge (repair ``inner_edge``),
    within 0.6 px of the rendered one in centre and radius, on every position and draw."""
    s = _sensor(lab_rig, "rgb")
    for c in MODEL_MISSED:
        tx, ty, tr = _true_circle(s, c)
        for draw in range(DRAWS):
            ctx = frame_context(s, _frame(s, c, draw), R, DetectConfig(), draw, HINT, None)
            guess = Circle(tx + 1.5, ty + 2.0, 1.2 * tr, 0.5, "blob")
            w = window(ctx, guess)
            assert isinstance(w, Window)
            first = first_pass(ctx, w, guess)
            assert isinstance(first, FirstPass), (c, draw, first)
            assert first.inner
            got = (first.cx + w.x0, first.cy + w.y0, first.r)
            assert np.hypot(got[0] - tx, got[1] - ty) < 0.6, (c, draw, got, (tx, ty, tr))
            assert abs(got[2] - tr) < 0.6, (c, draw, got, (tx, ty, tr))


def test_colour_rim_rejects_the_end_of_a_blob(
    lab_rig: Rig, monkeypatch: pytest.MonkeyPatch
) -> None:
    """rgb, no ball: the end of a red ellipse lying on the floor (a person panel seen at
    a grazing angle), of the hint's hue, is outlined by a circle over 230° whose
    silhouette passes the other checks in some noise draws (the bench's ball-less and
    ball frames detected it); its colour goes on beyond the circle on about a fifth of
    the rays, so ``colour_rim`` rejects it in every one of 8 draws. The balls of the
    tests above pass the check: their colour ends at the silhouette all round."""
    from ballcal.detect import verify

    assert "colour_rim" in [c.name for c in verify.FIT_CHECKS]
    s = _sensor(lab_rig, "rgb")
    blob_end = Circle(347.8, 362.5, 12.9, 0.5, "hough")  # the circle the bench accepted
    without = tuple(c for c in verify.FIT_CHECKS if c.name != "colour_rim")
    accepted_without = 0
    for draw in range(8):
        img = _frame(s, None, draw)
        ctx = frame_context(s, img, R, DetectConfig(), draw, HINT, None)
        res = refine_candidate(ctx, blob_end, grow=0, exact_guess=True)
        assert not isinstance(res, Fit), (draw, res.circle)
        with monkeypatch.context() as m:
            m.setattr(verify, "FIT_CHECKS", without)
            ctx = frame_context(s, img, R, DetectConfig(), draw, HINT, None)
            res = refine_candidate(ctx, blob_end, grow=0, exact_guess=True)
            accepted_without += int(isinstance(res, Fit))
    assert accepted_without >= 1


def test_model_fit_ranks_before_a_hough_fit(lab_rig: Rig) -> None:
    """Of two accepted fits of a frame on different objects, a model (or tracker)
    circle that passed every check wins over a Hough or disc-filter circle of better
    quality (a filter response: the bench's rgb frame whose 63 px ball lost to the blob
    end above); of the same object, and within a group, the better fit wins."""
    from ballcal.detect.frame import better_fit

    s = _sensor(lab_rig, "rgb")
    c = [0.1, -0.05, 1.6]
    tx, ty, tr = _true_circle(s, c)
    img = capture.render_frame(s, np.asarray(c), R, rng=np.random.default_rng(3))
    ctx = frame_context(s, img, R, DetectConfig(), 0, HINT, None)
    fit = refine_candidate(ctx, Circle(tx, ty, tr, 0.9, "onnx"))
    assert isinstance(fit, Fit)
    model = dataclasses.replace(fit, inlier_fraction=0.6)
    hough = dataclasses.replace(
        fit, circle=dataclasses.replace(fit.circle, source="hough"), inlier_fraction=1.0
    )
    weaker = dataclasses.replace(fit, inlier_fraction=0.3)
    assert hough.quality > model.quality > weaker.quality
    away = dataclasses.replace(
        hough, circle=dataclasses.replace(hough.circle, cx=hough.circle.cx + 3 * tr)
    )
    far = dataclasses.replace(
        weaker, circle=dataclasses.replace(weaker.circle, cx=weaker.circle.cx + 3 * tr)
    )
    assert not better_fit(away, model)  # another object: the model's circle stays
    assert better_fit(hough, model)  # the same ball: the better fit
    assert not better_fit(weaker, model) and better_fit(model, far)
