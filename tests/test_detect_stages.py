"""The detection stages' public behaviour: each stage run on its own against the
simulator's ground truth, the named checks, the stage configs' view of ``DetectConfig``,
and the trace hook (every stage's events, in order, changing no result)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from ballcal import capture
from ballcal.detect import (
    DetectConfig,
    PerModality,
    RgbdConfig,
    StageEvent,
    candidates,
    centre,
    context,
    detect_frame,
    repair,
    shipped_model,
    silhouette,
    verify,
)
from ballcal.detect.clipped import ClipConfig
from ballcal.detect.coarse import Circle
from ballcal.detect.config import stage_config
from ballcal.detect.frame import frame_context
from ballcal.schemas import Rig
from ballcal.schemas.gen import ballcal_pb2 as pb
from ballcal.schemas.rig import Modality

R = 0.12  # lab4 ball radius, metres
STAGE_CONFIGS = (
    candidates.CandidatesConfig,
    silhouette.SilhouetteConfig,
    verify.VerifyConfig,
    repair.RepairConfig,
    centre.CentreConfig,
    RgbdConfig,  # the rgbd fusion (detect/rgbd.py)
    ClipConfig,  # clipped rims (detect/clipped.py)
)


def _true_circle(s: object, c: np.ndarray) -> Circle:
    from ballcal.detect.refine import fit_circle

    cx, cy, r = fit_circle(capture.project_points(s, capture.sphere_rim_points(c, R, 180)))
    return Circle(cx, cy, r, 1.0, "onnx")


def test_every_option_is_read_by_a_stage_and_resolved_per_modality() -> None:
    """Each ``DetectConfig`` field is some stage config's (an option no stage reads would
    do nothing), each stage config field is a ``DetectConfig`` field of the same name, and
    per-modality options reach a stage as that modality's number or None."""
    names = {f.name for f in dataclasses.fields(DetectConfig)}
    read: set[str] = set()
    for cls in STAGE_CONFIGS:
        fields = {f.name for f in dataclasses.fields(cls)}
        assert fields <= names, (cls.__name__, fields - names)
        read |= fields
    assert read == names, names - read
    cfg = DetectConfig(shaded_fit=PerModality({Modality.IR: 7.0}))
    assert stage_config(repair.RepairConfig, cfg, Modality.IR).shaded_fit == 7.0
    assert stage_config(repair.RepairConfig, cfg, Modality.MONO).shaded_fit is None
    default = stage_config(centre.CentreConfig, DetectConfig(), Modality.IR)
    assert default.edge_model == 5.5 and default.limb_correction is None


@pytest.mark.parametrize("name", ["rgb", "mono", "ir", "depth"])
def test_silhouette_stage_alone_finds_the_rendered_ball(lab_rig: Rig, name: str) -> None:
    """The silhouette stage round the true circle (no candidates, no checks): its cone's
    centre is within 1 % of the rendered ball's range (intensity cameras; depth: the
    quantised silhouette, 3 %), over 4 noise draws; the disc checks and the fit checks
    pass it, and the 3D-centre stage keeps it within 0.5 % (depth: its sphere fit)."""
    s = lab_rig.sensor(name)
    c = np.array([0.15, -0.1, 1.8])
    for seed in range(4):
        img = capture.render_frame(s, c, R, rng=np.random.default_rng(seed))
        ctx = frame_context(s, img, R, DetectConfig(), seed, None, None)
        guess = _true_circle(s, c)
        w = silhouette.window(ctx, guess)
        assert isinstance(w, silhouette.Window)
        first = silhouette.first_pass(ctx, w, guess)
        assert not isinstance(first, context.Rejection), first
        cx, cy, rr = first.cx, first.cy, first.r
        assert abs(rr - guess.r) < 0.1 * guess.r
        assert silhouette.place(ctx, w, cx, cy, rr, False) is None
        e2 = silhouette.profiles(ctx, w, cx, cy, rr, narrow=False)
        disc = verify.measure_disc(ctx, w, cx, cy, rr, e2)
        assert verify.run_checks(ctx, verify.DISC_CHECKS, disc, guess) is None
        res = silhouette.cone(ctx, w, cx, cy, rr, e2, 0.0)
        assert isinstance(res, silhouette.ConeResult), res
        got = res.sil.cone.centre_m(R)
        tol = 0.03 if name == "depth" else 0.01
        assert np.linalg.norm(got - c) < tol * np.linalg.norm(c), (seed, got)
        st = verify.start_fit(ctx, w, guess, cx, cy, rr, disc, res, near_px=0.0, narrow=False)
        assert verify.run_checks(ctx, verify.FIT_CHECKS, st, guess) is None
        fit = verify.accepted_fit(ctx, st)
        if name == "depth":
            depth = centre.depth_fit(ctx, fit)
            assert isinstance(depth, context.Fit) and depth.detector_depth
            fit = depth
        fit = centre.refine_centre(ctx, fit)
        assert np.linalg.norm(fit.centre_m - c) < 0.005 * np.linalg.norm(c), (seed, fit.centre_m)


def test_checks_name_their_rejection(lab_rig: Rig) -> None:
    """Each check is named and rejects what it is for: a radius that puts the ball
    outside the working range fails ``working_range`` (radius_inconsistent), a ball
    whose rim leaves the image fails a border step, an empty wall fails ``contrast``."""
    s = lab_rig.sensor("mono")
    names = [ch.name for ch in verify.FIT_CHECKS]
    assert names == [
        "rim_fraction",
        "rms",
        "arc_gap",
        "border",
        "radial_gradient",
        "colour",
        "colour_rim",
        "working_range",
    ]
    assert [ch.name for ch in verify.DISC_CHECKS] == ["contrast", "contrasted_rays"]
    c = np.array([0.0, 0.0, 2.0])
    img = capture.render_frame(s, c, R, rng=np.random.default_rng(0))
    guess = _true_circle(s, c)
    events: list[StageEvent] = []
    # the same image with a ball of 1.2 m declared: the cone's centre is 20 m away
    ctx = frame_context(s, img, 10 * R, DetectConfig(), 0, None, events.append)
    from ballcal.detect.frame import refine_candidate

    rej = refine_candidate(ctx, guess)
    assert isinstance(rej, context.Rejection)
    assert rej.step == "working_range" and rej.reason == pb.REJECT_RADIUS_INCONSISTENT
    assert [(e.stage, e.name) for e in events] == [
        ("silhouette", "refine"),
        ("verify", "working_range"),
    ]
    # a guess beyond the border
    ctx = frame_context(s, img, R, DetectConfig(), 0, None, None)
    off = Circle(-guess.r, guess.cy, guess.r, 1.0, "onnx")
    rej = refine_candidate(ctx, off)
    assert isinstance(rej, context.Rejection) and rej.step == "guess_border"
    assert rej.reason == pb.REJECT_BORDER
    # nothing there: a uniform grey image
    flat = np.full_like(img, 120)
    ctx = frame_context(s, flat, R, DetectConfig(), 0, None, None)
    rej = refine_candidate(ctx, guess)
    assert isinstance(rej, context.Rejection) and rej.reason == pb.REJECT_NOT_FOUND


def test_trace_reports_every_stage_and_changes_nothing(lab_rig: Rig) -> None:
    """The trace hook: a detected frame's events go candidates → silhouette → verify
    (accepted) → frame (detected) with the observation's circle and centre; a rejected
    frame's end with its reason; with or without a trace the observation is the same."""
    s = lab_rig.sensor("mono")
    model = shipped_model()
    assert model is not None
    c = np.array([0.2, 0.1, 2.2])
    scene = capture.Scene.default(clutter="moderate")
    img = capture.render_frame(s, c, R, rng=np.random.default_rng(1), scene=scene)
    events: list[StageEvent] = []
    traced = detect_frame(s, img, R, model=model, seed=3, trace=events.append)
    plain = detect_frame(s, img, R, model=model, seed=3)
    assert traced.detected and plain.detected
    assert traced.centre_m is not None and plain.centre_m is not None
    assert np.array_equal(traced.centre_m, plain.centre_m)
    assert np.linalg.norm(traced.centre_m - c) < 0.01 * np.linalg.norm(c)
    stages = [e.stage for e in events]
    assert stages[0] == "candidates" and events[0].name == "onnx"
    assert stages[1] == "silhouette" and events[1].name == "refine"
    assert all(x in context.STAGES for x in stages)
    accepted = [e for e in events if e.name == "accepted"]
    assert accepted and accepted[0].candidate == 0
    last = events[-1]
    assert (last.stage, last.name) == ("frame", "detected")
    assert last.circle == traced.circle and last.refinements == traced.refinements
    # a ball-less frame: every candidate's rejection is traced, the frame's last
    empty = capture.render_frame(s, c, R, rng=np.random.default_rng(1), scene=scene, visible=False)
    events.clear()
    obs = detect_frame(s, empty, R, model=model, seed=3, trace=events.append)
    assert not obs.detected
    assert (events[-1].stage, events[-1].name) == ("frame", "rejected")
    assert events[-1].reason == obs.reason
    tried = {e.candidate for e in events if e.stage == "candidates"}
    rejected = {e.candidate for e in events if e.reason != pb.REJECT_NONE and e.candidate >= 0}
    assert tried and tried <= rejected


def test_candidates_stage_orders_the_tracker_first(lab_rig: Rig) -> None:
    """A tracked ball is tried at its predicted circle before any detector: the first
    traced candidate of the next frame is the tracker's, and it is accepted."""
    s = lab_rig.sensor("ir")
    state = candidates.TrackState()
    events: list[StageEvent] = []
    for k, x in enumerate((0.10, 0.12)):
        c = np.array([x, 0.0, 2.0])
        img = capture.render_frame(s, c, R, rng=np.random.default_rng(k))
        events.clear()
        obs = detect_frame(s, img, R, detector="hough", state=state, seed=k, trace=events.append)
        assert obs.detected
    firsts = [e for e in events if e.stage == "candidates"]
    assert firsts[0].name == "track"
    assert [e.candidate for e in events if e.name == "accepted"] == [0]


def _silhouette_rays(s: object, c: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3) unit rays to the exact silhouette of a sphere of radius R at ``c`` (sensor
    frame, m) and their angles round the cone's axis (rad)."""
    from ballcal.detect.geometry import pixels_to_rays

    px = capture.project_points(s, capture.sphere_rim_points(c, R, n))
    rays = pixels_to_rays(s, px)  # type: ignore[arg-type]
    a = c / np.linalg.norm(c)
    e1 = np.cross(a, [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(a, e1)
    return rays, np.arctan2(rays @ e2, rays @ e1)


def _move_rays(rays: np.ndarray, c: np.ndarray, off_rad: np.ndarray) -> np.ndarray:
    """Each ray turned by ``off_rad`` away from the axis towards ``c`` (+: outside the
    silhouette)."""
    a = c / np.linalg.norm(c)
    perp = rays - (rays @ a)[:, None] * a
    perp /= np.linalg.norm(perp, axis=1)[:, None]
    theta = np.arccos(np.clip(rays @ a, -1.0, 1.0)) + off_rad
    out = np.cos(theta)[:, None] * a + np.sin(theta)[:, None] * perp
    return out / np.linalg.norm(out, axis=1)[:, None]


def test_holder_cone_leaves_out_a_holder_arc(lab_rig: Rig) -> None:
    """Exact silhouette rays of a ~2.5 m rgb ball (~25 px, 120 rays) with 0.15 px noise,
    a third of them on one arc moved inside the inlier band — 0.3-0.5 px outwards (2-3 σ:
    a palm or fingers beside the rim) or 0.6-0.8 px inwards (a holder in front of it),
    8 seeds each: least squares over all of them is > 0.3 % off in range; the
    leave-arc-out test (``repair.holder_cone``) finds the arc on every seed, keeps none of
    the moved rays and puts the range within 0.2 % of the truth. On the same rims without
    a holder, and with the arc 0.2-0.3 px inwards (where a lit rim's gradient peaks lie),
    it leaves nothing out (rgb at the test's threshold z = 4: ``holder_arc`` on for rgb)."""
    from ballcal.detect.geometry import fit_cone

    s = lab_rig.sensor("rgb")
    blank = np.zeros((s.height_px, s.width_px, 3), np.uint8)
    on = DetectConfig(holder_arc=PerModality({Modality.RGB: 4.0}))
    for lo, hi in ((0.3, 0.5), (-0.8, -0.6)):
        for seed in range(8):
            rng = np.random.default_rng([seed, 20])
            c = np.array([0.2, -0.1, 2.5]) + rng.uniform(-0.2, 0.2, 3)
            n = 120
            rays, phi = _silhouette_rays(s, c, n)
            ctx = frame_context(s, blank, R, on, seed, None, None)
            f = ctx.f_px
            spacing_px = 2 * np.pi * (f * R / float(np.linalg.norm(c))) / n
            on_arc = np.mod(phi - rng.uniform(-np.pi, np.pi), 2 * np.pi) < 2 * np.pi / 3
            moved_px = np.where(on_arc, rng.uniform(lo, hi, n), 0.0)
            noise_px = rng.normal(0.0, 0.15, n)
            dist = float(np.linalg.norm(c))

            def range_err(cone: object, d: float = dist) -> float:
                return float(np.linalg.norm(cone.centre_m(R))) / d - 1.0  # type: ignore[attr-defined]

            inl = np.ones(n, dtype=bool)
            held = _move_rays(rays, c, (noise_px + moved_px) / f)
            ls = fit_cone(held)
            assert abs(range_err(ls)) > 0.003, (lo, seed, range_err(ls))
            out = repair.holder_cone(held, phi, ls, inl, spacing_px, ctx)
            assert out is not None, (lo, seed)
            cone, keep, _rms, arc = out
            assert abs(range_err(cone)) < 0.002, (lo, seed, range_err(cone))
            assert not keep[on_arc].any() and not (keep & arc).any(), (lo, seed)
            clean = _move_rays(rays, c, noise_px / f)
            assert repair.holder_cone(clean, phi, fit_cone(clean), inl, spacing_px, ctx) is None
            lit = _move_rays(rays, c, (noise_px - np.where(on_arc, 0.25, 0.0)) / f)
            assert repair.holder_cone(lit, phi, fit_cone(lit), inl, spacing_px, ctx) is None


def test_lts_cone_ignores_a_holder_along_the_rim(lab_rig: Rig) -> None:
    """Exact silhouette rays of a ~3 m ball (IR, ~12 px) with 0.15 px noise, a third of
    them on one arc moved 0.8-1.2 px outwards (fingers lying along the rim), 8 seeds:
    least squares over all of them puts the ball > 2 % near; the LTS cone
    (``repair.lts_cone``) refits at least half of them (it refuses the others: least
    squares stays), each within 1 % of the true range
    (the cone fit's own noise here is ~0.25 %), the median within 0.35 %, keeping under
    10 % of the moved rays; the same arc moved inwards (an inner contour, not a holder)
    is never refitted further than least squares."""
    from ballcal.detect.geometry import fit_cone

    s = lab_rig.sensor("ir")
    errs = []
    for seed in range(8):
        rng = np.random.default_rng(seed)
        c = np.array([0.2, -0.1, 3.0]) + rng.uniform(-0.2, 0.2, 3)
        rays, phi = _silhouette_rays(s, c, 72)
        blank = np.zeros((s.height_px, s.width_px), np.uint8)
        ctx = frame_context(s, blank, R, DetectConfig(), seed, None, None)
        f = ctx.f_px
        on_arc = np.mod(phi - rng.uniform(-np.pi, np.pi), 2 * np.pi) < 2 * np.pi / 3
        moved_px = np.where(on_arc, rng.uniform(0.8, 1.2, phi.size), 0.0)
        noise_px = rng.normal(0.0, 0.15, phi.size)
        dist = float(np.linalg.norm(c))

        def range_err(cone: object, d: float = dist) -> float:
            return float(np.linalg.norm(cone.centre_m(R))) / d - 1.0  # type: ignore[attr-defined]

        inl = np.ones(phi.size, dtype=bool)
        held = _move_rays(rays, c, (noise_px + moved_px) / f)
        ls = fit_cone(held)
        assert range_err(ls) < -0.02, (seed, range_err(ls))
        out = repair.lts_cone(held, ls, inl, ctx)
        if out is not None:
            cone, keep, _rms = out
            assert abs(range_err(cone)) < 0.01, (seed, range_err(cone))
            assert keep[on_arc].mean() < 0.1, seed
            errs.append(abs(range_err(cone)))
        inward = _move_rays(rays, c, (noise_px - moved_px) / f)
        ls_in = fit_cone(inward)
        out_in = repair.lts_cone(inward, ls_in, inl, ctx)
        if out_in is not None:
            assert range_err(out_in[0]) <= range_err(ls_in) + 1e-9, seed
    assert len(errs) >= 4, errs
    assert float(np.median(errs)) < 0.0035, errs
