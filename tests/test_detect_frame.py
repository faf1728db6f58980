"""Known-answer tests of detect_frame on frames rendered by the simulator (exact sphere
projection through each sensor's distortion), for every modality, plus bad input."""

from __future__ import annotations

import numpy as np
import pytest

from ballcal import capture
from ballcal.detect import (
    DetectConfig,
    Observation,
    OnnxDetector,
    PerModality,
    TrackState,
    detect_frame,
    reason_name,
    shipped_model,
)
from ballcal.schemas import Rig, SensorSpec
from ballcal.schemas.gen import ballcal_pb2 as pb
from ballcal.schemas.rig import Modality

R = 0.12  # lab4 ball radius, metres


def centres_in_view(s: SensorSpec, n: int, seed: int, z_range=(1.5, 4.0)) -> list[np.ndarray]:
    """Ball centres (sensor frame) whose silhouette lies well inside the image."""
    rng = np.random.default_rng(seed)
    out: list[np.ndarray] = []
    while len(out) < n:
        z = rng.uniform(*z_range)
        c = np.array([rng.uniform(-0.3, 0.3) * z, rng.uniform(-0.22, 0.22) * z, z])
        assert s.ref_from_sensor is not None
        c_ref = s.ref_from_sensor.matrix @ np.append(c, 1.0)
        if capture.whole_ball_visible(s, c_ref[None, :3], R, margin_px=4.0)[0]:
            out.append(c)
    return out


def room_draws(
    rig: Rig, sensor: str, c: np.ndarray, clutter: str, n: int
) -> tuple[SensorSpec, OnnxDetector, list[np.ndarray]]:
    """The rig's ``sensor`` with a 0.5-9 m working range, the shipped model, and ``n``
    noise draws (seeds 0..n-1) of the ball at ``c`` (m, sensor frame) in
    ``Scene.default(clutter)``."""
    import dataclasses

    from ballcal.capture.scene import Scene

    s = dataclasses.replace(rig.sensor(sensor), working_range_m=(0.5, 9.0))
    scene = Scene.default(clutter=clutter)
    model = shipped_model()
    assert model is not None
    imgs = [
        capture.render_frame(s, c, R, rng=np.random.default_rng(seed), scene=scene)
        for seed in range(n)
    ]
    return s, model, imgs


def run(s: SensorSpec, img: np.ndarray, **kw: object) -> Observation:
    return detect_frame(s, img, R, detector="hough", hint_rgb=(255, 110, 0), **kw)  # type: ignore[arg-type]


# tolerances: 3D centre error as a fraction of range (rgb/mono target 0.2 % median);
# IR is blurred and limb-darkened: the edge model takes it from 0.79 % median (1.3 %
# worst) with gradient peaks to 0.14 % (0.35 %) here; depth in millimetres.
LIMITS = {
    "rgb": (0.002, 0.006),
    # a half-contrast silhouette (wall of the same grey) read 1.7 % off until the outer-rim
    # test (it fitted an inner contour); it is now rejected, one of the misses below
    "mono": (0.002, 0.006),
    "ir": (0.004, 0.012),
}


@pytest.mark.parametrize("name", ["rgb", "mono", "ir"])
def test_intensity_known_answer(lab_rig: Rig, name: str) -> None:
    s = lab_rig.sensor(name)
    rng = np.random.default_rng(7)
    rel = []
    missed = []
    for i, c in enumerate(centres_in_view(s, 10, seed=11)):
        img = capture.render_frame(s, c, R, rng=rng, clutter="moderate")
        obs = run(s, img, seed=i)
        if not obs.detected:  # e.g. half the silhouette on a wall of the same grey
            missed.append(obs.detail)
            continue
        assert obs.reason == pb.REJECT_NONE and obs.detector == pb.DETECTOR_HOUGH
        assert obs.centre_m is not None and obs.covariance_m2 is not None
        rel.append(np.linalg.norm(obs.centre_m - c) / np.linalg.norm(c))
        # the covariance is a real covariance, much larger along the ray than across
        u = c / np.linalg.norm(c)
        w = np.linalg.eigvalsh(obs.covariance_m2)
        assert w[0] > 0 and u @ obs.covariance_m2 @ u > 20 * w[0]
    assert len(missed) <= (3 if name == "mono" else 2), missed
    med, worst = LIMITS[name]
    assert np.median(rel) < med, rel
    assert max(rel) < worst, rel


def test_ir_range_bias_at_2m(lab_rig: Rig) -> None:
    """The limb-darkened IR ball at 2 m (18 px radius), 12 seeded frames: the signed
    range error's median is within 0.15 % (3 mm) with the edge model; the gradient-peak
    silhouette alone reads it 0.4-0.6 % too far (measured 0.56 %)."""
    s = lab_rig.sensor("ir")
    rng = np.random.default_rng(21)
    dirs = [c / np.linalg.norm(c) for c in centres_in_view(s, 12, seed=4, z_range=(1.8, 2.0))]
    imgs = [capture.render_frame(s, 2.0 * u, R, rng=rng, clutter="moderate") for u in dirs]

    def range_errors(cfg: DetectConfig) -> list[float]:
        out = []
        for i, img in enumerate(imgs):
            obs = run(s, img, seed=i, config=cfg)
            assert obs.detected and obs.centre_m is not None, obs.detail
            out.append(float(np.linalg.norm(obs.centre_m)) - 2.0)
        return out

    model = range_errors(DetectConfig())
    grad = range_errors(DetectConfig(edge_model=PerModality()))
    assert abs(float(np.median(model))) < 0.0015 * 2.0, model
    assert 0.004 * 2.0 < float(np.median(grad)) < 0.008 * 2.0, grad


def test_rgb_exact_render_is_very_accurate(lab_rig: Rig) -> None:
    s = lab_rig.sensor("rgb")
    rng = np.random.default_rng(3)
    for i, c in enumerate(centres_in_view(s, 4, seed=5)):
        img = capture.render_frame(s, c, R, rng=rng, noise=False, clutter="none")
        obs = run(s, img, seed=i)
        assert obs.detected and obs.centre_m is not None
        assert np.linalg.norm(obs.centre_m - c) < 0.002 * np.linalg.norm(c)
        assert obs.fit_residual < 0.3  # px rms on the silhouette


def test_depth_known_answer(lab_rig: Rig) -> None:
    s = lab_rig.sensor("depth")
    rng = np.random.default_rng(8)
    errs = []
    for i, c in enumerate(centres_in_view(s, 8, seed=12, z_range=(1.5, 2.5))):
        img = capture.render_frame(s, c, R, rng=rng, clutter="moderate")  # Kinect-like noise
        assert img.dtype == np.uint16
        obs = detect_frame(s, img, R, detector="hough", seed=i)
        assert obs.detected, obs.detail
        assert obs.detector == pb.DETECTOR_DEPTH
        assert obs.centre_m is not None
        errs.append(np.linalg.norm(obs.centre_m - c))
    assert np.median(errs) < 0.005  # ≤ 5 mm median at ~2 m
    assert max(errs) < 0.012


def test_large_depth_ball_ends_the_search_on_its_tracked_circle(lab_rig: Rig) -> None:
    """A 90-100 px depth ball: the rim's grazing-angle dropouts leave about half its rays
    on the cone, yet its depth pixels lie on the sphere: the tracked circle's fit is good
    enough to end the search (one refinement per tracked frame), and the centre is right."""
    s = lab_rig.sensor("depth")
    rng = np.random.default_rng(3)
    state = TrackState()
    for i in range(4):
        c = np.array([0.01 * i, 0.03, 0.66])  # 95 px radius
        img = capture.render_frame(s, c, R, rng=rng, clutter="moderate")
        obs = detect_frame(s, img, R, detector="hough", state=state, seed=i)
        assert obs.detected and obs.centre_m is not None and obs.circle is not None, obs.detail
        assert obs.circle.r > 85
        assert np.linalg.norm(obs.centre_m - c) < 0.003
        if i > 0:
            assert obs.refinements == 1 and obs.confidence >= DetectConfig().good_quality


def test_tracking_follows_and_recovers(lab_rig: Rig) -> None:
    s = lab_rig.sensor("mono")
    rng = np.random.default_rng(2)
    state = TrackState()
    path = [np.array([-0.3 + 0.02 * k, 0.1, 2.5]) for k in range(6)]
    path.append(np.array([0.5, -0.3, 3.0]))  # a jump: the track is lost and must recover
    for i, c in enumerate(path):
        obs = run(s, capture.render_frame(s, c, R, rng=rng), state=state, seed=i)
        assert obs.detected, (i, obs.detail)
        assert obs.centre_m is not None
        assert np.linalg.norm(obs.centre_m - c) < 0.01 * np.linalg.norm(c)
    assert state.circle is not None and state.misses == 0


def test_no_ball_is_not_found_not_a_false_detection(lab_rig: Rig) -> None:
    rng = np.random.default_rng(9)
    for name in ("rgb", "mono", "ir", "depth"):
        s = lab_rig.sensor(name)
        img = capture.render_frame(s, [0, 0, 2.0], R, rng=rng, clutter="moderate", visible=False)
        obs = run(s, img)
        assert not obs.detected, (name, obs.centre_m)
        assert obs.reason != pb.REJECT_NONE and s.name in obs.detail


def test_ball_cut_by_border(lab_rig: Rig) -> None:
    s = lab_rig.sensor("rgb")
    k = s.camera_matrix
    z = 2.0
    c = np.array([(s.width_px - 1 - k[0, 2]) / k[0, 0] * z, 0.0, z])  # centre on the right edge
    img = capture.render_frame(s, c, R, rng=np.random.default_rng(0), clutter="none")
    obs = run(s, img)
    assert not obs.detected
    assert reason_name(obs.reason) == "border", obs.detail


def test_wrong_radius_is_inconsistent_with_depth(lab_rig: Rig) -> None:
    s = lab_rig.sensor("depth")
    c = np.array([0.1, 0.0, 2.0])
    img = capture.render_frame(s, c, R, rng=np.random.default_rng(1), clutter="none")
    obs = detect_frame(s, img, R * 0.6, detector="hough")
    assert not obs.detected
    assert obs.reason == pb.REJECT_RADIUS_INCONSISTENT, obs.detail


@pytest.mark.parametrize(
    ("shape", "dtype"),
    [((240, 320, 3), np.uint8), ((480, 640), np.uint8), ((480, 640, 3), np.float32)],
)
def test_bad_images_are_marked(lab_rig: Rig, shape: tuple[int, ...], dtype: type) -> None:
    s = lab_rig.sensor("rgb")
    obs = run(s, np.zeros(shape, dtype=dtype))
    if shape == (480, 640):  # a grey frame for an rgb sensor is fine: just no ball in it
        assert not obs.detected and obs.reason == pb.REJECT_NOT_FOUND
        return
    assert not obs.detected
    assert obs.reason == pb.REJECT_OTHER
    assert "rgb" in obs.detail and ("640x480" in obs.detail or "uint8" in obs.detail)


def test_work_budget_is_enforced(lab_rig: Rig) -> None:
    s = lab_rig.sensor("mono")
    img = capture.render_frame(s, [0, 0, 2.0], R, rng=np.random.default_rng(0), clutter="high")
    obs = run(s, img, config=DetectConfig(max_refinements=0))
    assert not obs.detected and obs.reason == pb.REJECT_TIME_BUDGET
    assert obs.refinements == 0 and "work budget of 0 refinements" in obs.detail
    # a frame of clutter only: the search stops within the budget (a candidate started
    # before it ran out may still re-try on its outer circles: at most 2 more)
    empty = capture.render_frame(s, [0, 0, -5.0], R, rng=np.random.default_rng(1), clutter="high")
    for budget in (1, 3, DetectConfig().max_refinements):
        obs = run(s, empty, config=DetectConfig(max_refinements=budget))
        assert not obs.detected and 0 < obs.refinements <= budget + 2, (budget, obs)
    # and a whole heavy-clutter search stays far below the seconds Hough can take
    state = TrackState()
    worst = max(run(s, img, state=state).elapsed_s for _ in range(3))
    assert worst < 0.5


def test_observation_proto_round_trip(lab_rig: Rig) -> None:
    s = lab_rig.sensor("rgb")
    c = np.array([0.2, 0.1, 2.2])
    obs = run(s, capture.render_frame(s, c, R, rng=np.random.default_rng(0)))
    msg = obs.to_proto(frame_index=7, source_stamp_ns=123, frame_id=s.frame_id)
    back = pb.BallObservation.FromString(msg.SerializeToString())
    assert back.detected and back.frame_index == 7 and back.source_stamp_ns == 123
    assert np.allclose(back.centre_m, obs.centre_m)
    cov = np.array(back.covariance_m2).reshape(3, 3)
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)


# seed-2 log of lab4 at 4-5 m: the ball, lit from above, is brighter than the wall on its
# top and as dark as (or darker than) the wall on its bottom. The strongest gradients on
# many profiles are the shading inside the ball (the lit cap's contour), not the rim: a
# circle on them was 1-3 px too small and put the centre 5-20 % too far. (Still wrong:
# a rim seen on the top only, e.g. centre (-0.4536, 1.0459, 4.8309), see docs/detection.md.)
SHADED_MONO = [
    (np.array([-0.3952, 0.8703, 4.8771]), (331.0, 345.9, 10.17)),  # the cap as the guess
    (np.array([-0.3542, 0.7317, 4.8953]), (330.8, 325.9, 9.93)),
    (np.array([-0.7449, 1.3581, 4.0519]), (264.8, 440.2, 14.15)),
]


@pytest.mark.parametrize("k", range(len(SHADED_MONO)))
def test_shaded_ball_on_matching_wall_is_accurate_or_rejected(lab_rig: Rig, k: int) -> None:
    from ballcal.capture.scene import Scene
    from ballcal.detect.coarse import Circle

    s = lab_rig.sensor("mono")
    c, (gx, gy, gr) = SHADED_MONO[k]
    scene = Scene.for_rig(lab_rig, clutter="moderate", seed=2)
    img = capture.render_frame(s, c, R, rng=np.random.default_rng(k), scene=scene)
    for state in (TrackState(circle=Circle(gx, gy, gr, 0.9, "track")), TrackState()):
        obs = run(s, img, state=state, seed=k)
        if obs.detected:
            assert obs.centre_m is not None
            err_mm = 1000 * float(np.linalg.norm(obs.centre_m - c))
            assert err_mm < 0.02 * 1000 * float(np.linalg.norm(c)), (err_mm, obs.circle)
        else:
            assert obs.reason in (pb.REJECT_POOR_FIT, pb.REJECT_LOW_CONFIDENCE), obs.detail


def test_dark_side_rim_closes_the_arc_gap(lab_rig: Rig) -> None:
    """A ball lit from above whose dark lower half is nearly the grey of the floor behind
    it: the terminator's shading outweighs the weak rim on those profiles, the inliers
    cover the lit top only (arc gap > 150°) and the fit used to be rejected. Re-searching
    the gap rays near the fitted circle (``gap_search_px``) finds the weak rim and the
    ball is detected, within 1.5 % of its range (truth: the rendered centre)."""
    c = np.array([0.0313, 0.9521, 3.8849])  # 4 m, low in the image, in front of the floor
    s, model, imgs = room_draws(lab_rig, "mono", c, "high", 5)
    rejected = 0
    for seed, img in enumerate(imgs):
        # (the shading fit, which finds these frames too, off)
        off_cfg = DetectConfig(gap_search_px=0.0, shaded_fit=PerModality())
        off = detect_frame(s, img, R, model=model, config=off_cfg)
        rejected += int(not off.detected and "too short an arc" in off.detail)
        on = detect_frame(s, img, R, model=model)
        assert on.detected and on.centre_m is not None, (seed, on.detail)
        err = float(np.linalg.norm(on.centre_m - c))
        assert err < 0.015 * float(np.linalg.norm(c)), (seed, err)
    assert rejected >= 3  # without the re-search most of these frames fail the arc check


def test_lit_cap_contour_is_not_taken_for_the_rim(lab_rig: Rig) -> None:
    """A ball at 4 m low in the image, lit from above, its dark lower half nearly the
    floor's grey: the lit cap's contour (rim on top, terminator below) is a circle ~1 px
    smaller than the silhouette, and fitted alone it put the centre ~10 % too far in
    some noise draws. The rim searched outside the fit's uncovered rays (``outer_rim_px``)
    moves the fit to the silhouette: no detection ≥ 1.5 % off (truth: the rendered
    centre), where without it at least one is ≥ 5 % off."""
    import dataclasses

    from ballcal.capture.scene import Scene
    from ballcal.detect import shipped_model

    s = dataclasses.replace(lab_rig.sensor("mono"), working_range_m=(0.5, 9.0))
    c = np.array([0.8038, 0.7776, 3.8405])
    scene = Scene.default(clutter="none")
    model = shipped_model()
    assert model is not None
    d = float(np.linalg.norm(c))
    worst_off, worst_on, found = 0.0, 0.0, 0
    for seed in range(6):
        img = capture.render_frame(s, c, R, rng=np.random.default_rng(seed), scene=scene)
        off = detect_frame(s, img, R, model=model, seed=seed, config=DetectConfig(outer_rim_px=0))
        on = detect_frame(s, img, R, model=model, seed=seed)
        if off.detected and off.centre_m is not None:
            worst_off = max(worst_off, float(np.linalg.norm(off.centre_m - c)) / d)
        if on.detected and on.centre_m is not None:
            found += 1
            worst_on = max(worst_on, float(np.linalg.norm(on.centre_m - c)) / d)
        else:
            assert on.reason == pb.REJECT_POOR_FIT, on.detail
    assert worst_off >= 0.05
    assert found >= 4 and worst_on < 0.015, (found, worst_on)


@pytest.mark.parametrize("name", ["rgb", "mono"])
def test_reported_circle_is_the_silhouette(lab_rig: Rig, name: str) -> None:
    """The observation's image circle (overlays, tracking) is fitted through the
    silhouette inliers: within 0.5 px of the ball's true image circle (a circle through
    its projected rim) for 60-80 px balls found without tracking. The first pass's circle
    it replaced was up to ~5 px off on such balls."""
    from ballcal.detect.refine import fit_circle

    s = lab_rig.sensor(name)
    rng = np.random.default_rng(5)
    found = 0
    for i, c in enumerate(centres_in_view(s, 6, seed=3, z_range=(0.9, 1.2))):
        img = capture.render_frame(s, c, R, rng=rng, clutter="moderate")
        obs = run(s, img, seed=i)
        if not obs.detected:
            continue
        found += 1
        assert obs.circle is not None
        tx, ty, tr = fit_circle(capture.project_points(s, capture.sphere_rim_points(c, R, 180)))
        assert np.hypot(obs.circle.cx - tx, obs.circle.cy - ty) < 0.5, (obs.circle, tx, ty)
        assert abs(obs.circle.r - tr) < 0.5, (obs.circle.r, tr)
    assert found >= 4


def test_circle_on_box_edges_is_rejected_as_not_radial(lab_rig: Rig) -> None:
    """A ball-less IR frame (high clutter, a room whose boxes' soft edges and corners fit a
    small circle within every other check): without the radial-gradient test it gives a
    detection; with it (the default) it is rejected, naming the test. Truth: there is
    no ball in the frame."""
    import dataclasses

    from ballcal.detect import shipped_model

    s = dataclasses.replace(lab_rig.sensor("ir"), working_range_m=(0.5, 9.0))
    scene = capture.Scene.default(clutter="high", seed=1104)
    img = capture.render_frame(
        s, [0, 0, 2.0], R, rng=np.random.default_rng([0, 104]), scene=scene, visible=False
    )
    model = shipped_model()
    assert model is not None
    off = detect_frame(
        s, img, R, model=model, config=DetectConfig(max_tangential_gradient=PerModality())
    )
    assert off.detected
    on = detect_frame(s, img, R, model=model)
    assert not on.detected and pb.REJECT_POOR_FIT in dict(on.other_reasons), on.detail
    # the frame reports its most likely candidate's rejection (a disc-filter circle cut
    # by the border); the circle that passed without the test, tried alone, names it
    from ballcal.detect import Circle

    assert off.circle is not None
    alone = _FixedModel([Circle(off.circle.cx, off.circle.cy, off.circle.r, 0.9, "onnx")])
    one = detect_frame(s, img, R, model=alone, detector="onnx")  # type: ignore[arg-type]
    assert not one.detected and "not radial" in one.detail, one.detail


def test_half_hidden_rim_of_a_shaded_ball_is_enough_at_4m(lab_rig: Rig) -> None:
    """A ball at 4 m in front of the floor, lit from above, its dark side the floor's
    grey: the visible rim covers 150-210° only. The 150° arc limit of small circles
    rejected most noise draws (one passed 2.3 % off); circles ≥ ``large_ball_px`` may
    leave a 210° gap (RMS ≤ ``large_max_rms_px``): every draw is detected within 1 % of
    the range (truth: the rendered centre)."""
    c = np.array([0.371, 1.270, 3.775])
    s, model, imgs = room_draws(lab_rig, "mono", c, "moderate", 6)
    old = DetectConfig(
        large_max_arc_gap_deg=150.0, large_max_rms_px=PerModality(), shaded_fit=PerModality()
    )
    short_arc = 0
    for seed, img in enumerate(imgs):
        before = detect_frame(s, img, R, model=model, seed=seed, config=old)
        short_arc += int(not before.detected and "too short an arc" in before.detail)
        now = detect_frame(s, img, R, model=model, seed=seed)
        assert now.detected and now.centre_m is not None, (seed, now.detail)
        err = float(np.linalg.norm(now.centre_m - c)) / float(np.linalg.norm(c))
        assert err < 0.01, (seed, err)
    assert short_arc >= 3


def test_large_ball_against_a_wall_of_its_brightness_is_found(lab_rig: Rig) -> None:
    """A 74 px mono ball at 1 m in front of a bright wall and the floor (high clutter):
    on over half of the 48 first-pass rays the strongest edge is clutter (the wall's
    edge, posters, the checkerboard), so no circle fitted the strongest edges and the
    frame was lost. Each ray's second edge joining the first pass (circles ≥
    ``second_edge_min_radius_px``) finds it: every noise draw detected within 0.5 % of
    the range (truth: the rendered centre); without it the next fallback, each ray's
    innermost significant edge (repair ``inner_edge``: the clutter lies outside the
    rim), finds every draw too."""
    import math

    c = np.array([-0.158, 0.174, 0.975])
    s, model, imgs = room_draws(lab_rig, "mono", c, "high", 6)
    for seed, img in enumerate(imgs):
        now = detect_frame(s, img, R, model=model, seed=seed)
        assert now.detected and now.centre_m is not None, (seed, now.detail)
        assert float(np.linalg.norm(now.centre_m - c)) < 0.005 * float(np.linalg.norm(c))
    off = DetectConfig(second_edge_min_radius_px=math.inf)
    for seed, img in enumerate(imgs):
        inner = detect_frame(s, img, R, model=model, seed=seed, config=off)
        assert inner.detected and inner.centre_m is not None, (seed, inner.detail)
        assert float(np.linalg.norm(inner.centre_m - c)) < 0.005 * float(np.linalg.norm(c))


def test_ball_whose_dark_side_is_the_floor_is_located_by_its_shading(lab_rig: Rig) -> None:
    """A 12.7 px mono ball at 5.9 m, low in front of the floor and the wall/floor line:
    its unlit lower half has the floor's grey, so the profiles there find the shading
    ramp 1-6 px inside the rim and the edge fits are the lit cap's contour (rejected on
    their RMS, or 10-30 % too far). The shading fit (``DetectConfig.shaded_fit``)
    locates the circle and the edges near it give the centre: every noise draw within
    1 % of the range (truth: the rendered centre); without it at most 2 of 6 are found."""
    c = np.array([-0.117, 1.200, 5.878])
    s, model, imgs = room_draws(lab_rig, "mono", c, "moderate", 6)
    without = DetectConfig(shaded_fit=PerModality())
    found_without = 0
    for seed, img in enumerate(imgs):
        now = detect_frame(s, img, R, model=model, seed=seed)
        assert now.detected and now.centre_m is not None, (seed, now.detail)
        err = float(np.linalg.norm(now.centre_m - c)) / float(np.linalg.norm(c))
        assert err < 0.01, (seed, err)
        before = detect_frame(s, img, R, model=model, seed=seed, config=without)
        found_without += int(before.detected)
    assert found_without <= 2


def test_rgb_ball_through_jpeg_passes_the_large_circle_rms_bound(lab_rig: Rig) -> None:
    """A 17 px rgb ball at 3.9 m through the recorder's JPEG q90: the 8×8 blocks move
    its edge points, and correct fits (0.2-0.3 % off) come out at 0.29-0.30 px RMS. With
    the small circles' 0.28 px bound half the draws were rejected; rgb circles
    ≥ ``large_ball_px`` have 0.30 px: 7 of 8 draws are detected (the 8th is at 0.31 px),
    each within 1 % of the range (truth: the rendered centre). The old bound is measured
    without the robust trim and the two-peak retry (which rescue such fits on their
    own)."""
    from ballcal.schemas.messages import compressed_image, decode_image

    hint = lab_rig.ball.colour_hint_rgb
    c = np.array([-0.501, 0.812, 3.885])
    s, model, raws = room_draws(lab_rig, "rgb", c, "moderate", 8)
    old = DetectConfig(
        large_max_rms_px=PerModality({Modality.MONO: 0.34}), trim_sigmas=0, two_peak_retry=False
    )
    found, found_old = 0, 0
    for seed, raw in enumerate(raws):
        img = decode_image(compressed_image(raw, s.frame_id, 0, quality=90))
        now = detect_frame(s, img, R, model=model, hint_rgb=hint, seed=seed)
        if now.detected:
            assert now.centre_m is not None
            err = float(np.linalg.norm(now.centre_m - c)) / float(np.linalg.norm(c))
            assert err < 0.01, (seed, err)
            found += 1
        else:
            assert "residual" in now.detail, now.detail
        before = detect_frame(s, img, R, model=model, hint_rgb=hint, seed=seed, config=old)
        found_old += int(before.detected)
    assert found >= 7
    assert found_old <= 5


def test_large_ball_near_the_border_is_not_rejected_for_its_coarse_circle(
    lab_rig: Rig, monkeypatch: pytest.MonkeyPatch
) -> None:
    """An 85 px mono ball at 0.9 m whose rim comes within 3 px of the image's top edge:
    the model's radius and the first pass's circle are up to ~12 % large, so checking
    them against the border rejected the ball. Coarse circles may reach
    ``COARSE_BORDER_SLACK`` radii past it, the reported circle may not: every noise draw
    is detected within 0.1 % of the range (truth: the rendered centre), its circle
    inside the image; without the slack every draw is a ``border`` rejection."""
    import ballcal.detect.silhouette as silhouette_mod

    c = np.array([-0.411, -0.221, 0.885])
    s, model, imgs = room_draws(lab_rig, "mono", c, "moderate", 6)
    for seed, img in enumerate(imgs):
        now = detect_frame(s, img, R, model=model, seed=seed)
        assert now.detected and now.centre_m is not None and now.circle is not None, now.detail
        err = float(np.linalg.norm(now.centre_m - c)) / float(np.linalg.norm(c))
        assert err < 0.001, (seed, err)
        assert now.circle.cy - now.circle.r > 1.5 and now.circle.cx - now.circle.r > 1.5
    monkeypatch.setattr(silhouette_mod, "COARSE_BORDER_SLACK", 0.0)
    for seed, img in enumerate(imgs):
        before = detect_frame(s, img, R, model=model, seed=seed)
        assert not before.detected and before.reason == pb.REJECT_BORDER, before.detail


def test_ball_seen_all_round_needs_fewer_rim_rays(lab_rig: Rig) -> None:
    """A 77 px mono ball at 1 m whose lit top has the bright wall's grey and whose bottom
    meets the floor's checkerboard: on two thirds of the rays the strongest edge is a
    poster's or a tile's, 8-13 px outside the rim, and only 32-34 % of the rays are on
    the cone — under ``min_rim_fraction`` (35 %), though the inliers go all round the
    ball. With no gap over ``round_gap_deg`` 25 % suffice: every noise draw is detected
    within 0.2 % of the range (truth: the rendered centre); with 35 % half were not
    (measured without the two-peak retry and the robust trim, which find these rims on
    their own: each ray's second edge is the rim)."""
    c = np.array([-0.134, 0.181, 0.974])
    s, model, imgs = room_draws(lab_rig, "mono", c, "moderate", 6)
    old = DetectConfig(min_rim_fraction_round=0.35, trim_sigmas=0, two_peak_retry=False)
    found_old = 0
    for seed, img in enumerate(imgs):
        now = detect_frame(s, img, R, model=model, seed=seed)
        assert now.detected and now.centre_m is not None, (seed, now.detail)
        err = float(np.linalg.norm(now.centre_m - c)) / float(np.linalg.norm(c))
        assert err < 0.002, (seed, err)
        found_old += int(detect_frame(s, img, R, model=model, seed=seed, config=old).detected)
    assert found_old <= 4


class _FixedModel:
    """A stand-in for the ONNX model that returns fixed candidates."""

    def __init__(self, cands: list[object]) -> None:
        self.cands = cands

    def detect(self, u8: np.ndarray, img: np.ndarray) -> list[object]:
        del u8, img
        return list(self.cands)


def test_reason_is_the_most_likely_candidates(lab_rig: Rig) -> None:
    """A whole ball rejected for its colour and a clutter disc cut by the border: the
    frame reports the ball's reason (the model's best candidate), whichever was tried
    last and although ``border`` got further through the checks, and counts the other."""
    import cv2

    from ballcal.detect import Circle
    from ballcal.detect.geometry import project_points

    s = lab_rig.sensor("rgb")
    c = np.array([0.0, 0.0, 2.0])
    img = capture.render_frame(s, c, R, rng=np.random.default_rng(0), clutter="none")
    cv2.circle(img, (s.width_px - 6, 100), 30, (200, 60, 40), thickness=-1)  # clutter
    px = project_points(s, c[None, :])[0]
    ball = Circle(float(px[0]), float(px[1]), float(s.camera_matrix[0, 0]) * R / 2.0, 0.9, "onnx")
    clutter = Circle(s.width_px - 6.0, 100.0, 30.0, 0.4, "onnx")
    for cands in ([ball, clutter], [clutter, ball]):
        model = _FixedModel(cands)
        obs = detect_frame(s, img, R, detector="onnx", model=model, hint_rgb=(0, 0, 255))  # type: ignore[arg-type]
        assert not obs.detected
        assert obs.reason == pb.REJECT_LOW_CONFIDENCE, obs.detail
        assert "not the ball's colour" in obs.detail and "circle 320,240" in obs.detail
        assert obs.other_reasons == ((pb.REJECT_BORDER, 1),), obs.detail
        assert "other candidates: 1 border" in obs.detail
    # the clutter alone: its own reason
    alone = detect_frame(
        s, img, R, detector="onnx", model=_FixedModel([clutter]), hint_rgb=(0, 0, 255)
    )  # type: ignore[arg-type]
    assert alone.reason == pb.REJECT_BORDER and alone.other_reasons == (), alone.detail


def test_most_likely_failure_ranking() -> None:
    from ballcal.detect import CandidateFailure, Circle, most_likely_failure

    def f(src: str, score: float, order: int) -> CandidateFailure:
        return CandidateFailure(pb.REJECT_POOR_FIT, src, Circle(0, 0, 5, score, src), order)

    hough = f("hough", 0.5, 2)
    onnx = f("onnx", 0.4, 1)
    track = f("track", 0.4, 0)
    none = CandidateFailure(pb.REJECT_NOT_FOUND, "no circle found", None, 3)
    # model and tracker candidates before Hough's whatever their scores; equal scores:
    # the one tried first
    assert most_likely_failure([hough, onnx, track, none]) is track
    assert most_likely_failure([hough, onnx, none]) is onnx
    assert most_likely_failure([hough, f("hough", 0.7, 5), none]).order == 5
    assert most_likely_failure([none]) is none
