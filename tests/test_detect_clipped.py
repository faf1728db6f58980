"""Overexposed balls: the simulator forms a clipped frame in a sensor's order, and the
clipped-edge model (``clip_blur_px``) recovers the rim from what is left below the clip."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from ballcal import capture
from ballcal.capture.render import LOOKS
from ballcal.detect import DetectConfig, detect_frame, detect_log
from ballcal.detect.clipped import blur_residuals, clipped_rim, estimate_clip_blur_px
from ballcal.detect.refine import fit_circle
from ballcal.schemas import Rig
from ballcal.schemas.rig import Modality

R = 0.12  # lab4 ball radius, metres


def _positions(s: object, rng: np.random.Generator, n: int) -> list[np.ndarray]:
    """``n`` ball centres (sensor frame, m) 1.5-3.5 m away, the ball well inside the
    image (the middle half of each axis)."""
    k = s.camera_matrix  # type: ignore[attr-defined]
    out = []
    for _ in range(n):
        u = rng.uniform(0.25, 0.75) * s.width_px  # type: ignore[attr-defined]
        v = rng.uniform(0.25, 0.75) * s.height_px  # type: ignore[attr-defined]
        ray = np.array([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], 1.0])
        out.append(rng.uniform(1.5, 3.5) * ray / np.linalg.norm(ray))
    return out


def test_overexposed_frame_clips_after_blur_and_noise(lab_rig: Rig) -> None:
    """A ball 2.2x over the clip level: every pixel inside it reads exactly 255 (the sensor
    clips after its noise), and outside the clipped disc the image keeps the lower part of
    the blurred edge - the clip-level crossing lies outside the true rim by about
    σ·Φ⁻¹(1 - (255 - B)/(L - B)), as the analytic blurred step cut at 255 puts it."""
    from scipy.special import ndtri

    s = dataclasses.replace(lab_rig.sensor("ir"), working_range_m=(0.5, 9.0))
    c = np.array([0.05, -0.03, 2.0])
    img = capture.render_frame(s, c, R, rng=np.random.default_rng(3), gain=2.2)
    ref = capture.render_frame(s, c, R, rng=np.random.default_rng(3), noise=False)
    rim = capture.project_points(s, capture.sphere_rim_points(c, R, 360))
    centre = rim.mean(axis=0)
    r_true = float(np.mean(np.linalg.norm(rim - centre, axis=1)))
    yy, xx = np.mgrid[0 : s.height_px, 0 : s.width_px]
    d = np.hypot(xx - centre[0], yy - centre[1])
    assert np.all(img[d < r_true - 2.0] == 255)
    # the clipped disc's radius (where the image first reaches 250, per 1-px ring)
    rings = [
        float(np.median(img[(d >= r) & (d < r + 0.5)]))
        for r in np.arange(r_true - 2, r_true + 4, 0.5)
    ]
    radii = np.arange(r_true - 2, r_true + 4, 0.5) + 0.25
    grown = float(radii[max(i for i, v in enumerate(rings) if v >= 250)]) - r_true
    b = float(np.median(img[(d > r_true + 4) & (d < r_true + 7)]))
    lvl = float(np.median(ref[(d > r_true - 1.0) & (d < r_true - 0.5)])) * 2.2
    sg = float(np.hypot(LOOKS[Modality.IR].blur_sigma_px, np.sqrt(1 / 12)))
    expect = sg * float(ndtri(1.0 - (250.0 - b) / (lvl - b)))
    assert expect > 0.3 and abs(grown - expect) < 0.5, (grown, expect)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_clipped_edge_model_recovers_the_range_of_an_overexposed_ir_ball(
    lab_rig: Rig, seed: int
) -> None:
    """Overexposed IR balls (gain 1.8-2.6, 1.5-3.5 m, the whole ball clipped), against
    the simulator's truth: with the camera's lens blur (``clip_blur_px``; the
    simulator's, LOOKS) the median range error over the frames is under 1 % (its worst
    under 3 %), unflagged; with the clipped-edge model off (``clip_estimate_blur``
    False) the clipped disc reads the ball too near, by more than 2 % (median); by
    default (the blur estimated with each rim) the median absolute range error is under
    0.6 × the model-off one, and both are flagged ``rim_clipped`` (the range is
    uncertain)."""
    s = dataclasses.replace(lab_rig.sensor("ir"), working_range_m=(0.5, 9.0))
    rng = np.random.default_rng([seed, 20])
    on = DetectConfig(clip_blur_px={Modality.IR: LOOKS[Modality.IR].blur_sigma_px})
    off = DetectConfig(clip_estimate_blur=False)
    est = DetectConfig()
    errs: dict[int, list[float]] = {id(on): [], id(off): [], id(est): []}
    for i, c in enumerate(_positions(s, rng, 8)):
        img = capture.render_frame(s, c, R, rng=rng, gain=float(rng.uniform(1.8, 2.6)))
        dist = float(np.linalg.norm(c))
        for cfg in (on, off, est):
            o = detect_frame(s, img, R, detector="hough", seed=i, config=cfg)
            assert o.detected and o.centre_m is not None, o.detail
            assert o.rim_clipped is (cfg is not on)  # without the given blur: flagged
            errs[id(cfg)].append(100.0 * (float(np.linalg.norm(o.centre_m)) / dist - 1.0))
    err_on, err_off, err_est = errs[id(on)], errs[id(off)], errs[id(est)]
    assert np.median(np.abs(err_on)) < 1.0 and np.max(np.abs(err_on)) < 3.0, err_on
    assert np.median(err_off) < -2.0, err_off
    assert np.median(np.abs(err_est)) < 0.6 * np.median(np.abs(err_off)), (err_est, err_off)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_pooled_blur_estimate_on_rims_located_at_the_truth(lab_rig: Rig, seed: int) -> None:
    """The lens blur is identified by the clipped rims of several frames together, not
    by one: on 8 overexposed IR balls (the window round the simulator's true circle) the
    joint estimate (:func:`estimate_clip_blur_px`) lies within 0.06 px of the
    simulator's 0.8 px, while the single frames' estimates spread over more than
    0.15 px."""
    s = dataclasses.replace(lab_rig.sensor("ir"), working_range_m=(0.5, 9.0))
    rng = np.random.default_rng([seed, 21])
    curves = []
    for c in _positions(s, rng, 8):
        img = capture.render_frame(s, c, R, rng=rng, gain=float(rng.uniform(1.8, 2.6)))
        cx, cy, r = fit_circle(capture.project_points(s, capture.sphere_rim_points(c, R, 180)))
        curve = blur_residuals(img, cx, cy, r)
        assert curve is not None
        curves.append(curve)
    truth = LOOKS[Modality.IR].blur_sigma_px
    pooled = estimate_clip_blur_px(curves)
    assert pooled is not None and abs(pooled - truth) < 0.06, pooled
    single = [estimate_clip_blur_px([c]) for c in curves]
    single_f = [v for v in single if v is not None]
    assert len(single_f) < len(single) or np.ptp(single_f) > 0.15, single


def test_clipped_rim_on_an_analytic_disc() -> None:
    """A disc (r = 15 px) 3x over the clip level, blurred by σ = 0.8 px (plus the pixel
    aperture), cut at 255: the rim is found within 0.1 px (median over rays) of the
    truth, where the clip crossing lies ~1.2 px outside it."""
    from scipy.special import ndtr

    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:64, 0:64]
    cx, cy, r = 31.3, 32.6, 15.0
    sg = float(np.hypot(0.8, np.sqrt(1 / 12)))
    b, lvl = 120.0, 3.0 * 255.0
    img = b + (lvl - b) * ndtr((r - np.hypot(xx - cx, yy - cy)) / sg)
    img = np.clip(np.round(img + rng.normal(0, 2.0, img.shape)), 0, 255)
    rim = clipped_rim(img, cx, cy, r + 1.2, 96, 0.8)
    assert np.count_nonzero(rim.ok) > 80
    assert abs(float(np.median(rim.radius_px[rim.ok])) - r) < 0.1


def test_log_summary_warns_of_clipped_rims(lab_rig: Rig, tmp_path: Path) -> None:
    """A log whose IR camera overexposes x2.2: detection without ``clip_blur_px`` counts
    the IR detections with a clipped rim and warns, naming the sensor; the other cameras
    (nominal exposure) have none; with the blur given none is flagged."""
    log = tmp_path / "over.mcap"
    capture.simulate(lab_rig, log, frames=8, seed=2, faults=capture.FaultSpec(exposure={"ir": 2.2}))
    summary = detect_log(log, tmp_path / "a.centres.mcap", detector="hough", workers=1)
    ir = summary.sensors["ir"]
    assert ir.detections >= 4 and ir.rim_clipped == ir.detections, ir
    assert all(summary.sensors[n].rim_clipped == 0 for n in ("rgb", "mono", "depth"))
    assert "WARNING sensor ir: " in summary.describe()
    cfg = DetectConfig(clip_blur_px={Modality.IR: LOOKS[Modality.IR].blur_sigma_px})
    again = detect_log(log, tmp_path / "b.centres.mcap", detector="hough", config=cfg)
    assert again.sensors["ir"].rim_clipped == 0
    assert "WARNING" not in again.describe()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_overexposed_frames_without_the_ball_give_no_detection(lab_rig: Rig, seed: int) -> None:
    """The false detections of the overexposed IR class are clipped balls read too near,
    not other contours: the same room at the same exposures (gain 1.8-2.6) without the
    ball gives no detection (the blown-out scene's own contours pass no check)."""
    s = dataclasses.replace(lab_rig.sensor("ir"), working_range_m=(0.5, 9.0))
    rng = np.random.default_rng([seed, 22])
    for i, c in enumerate(_positions(s, rng, 4)):
        img = capture.render_frame(
            s, c, R, rng=rng, gain=float(rng.uniform(1.8, 2.6)), visible=False
        )
        o = detect_frame(s, img, R, detector="hough", seed=i)
        assert not o.detected, o.circle


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_blur_estimated_over_a_log_beats_the_gradient_peaks(lab_rig: Rig, seed: int) -> None:
    """The first pass of ``ballcal detect`` (:func:`sensor_clip_blur_px`: one blur for
    the first clipped balls of a log) on 12 overexposed IR frames, against the
    simulator's truth: the blur lies within 0.3 px of the simulator's 0.8 px (it reads
    low: the estimate is weakly identified) and the frames detected with it have a median
    absolute range error under 0.8 × the gradient peaks' (the clipped-edge model off)."""
    from ballcal.detect.clipped import sensor_clip_blur_px

    s = dataclasses.replace(lab_rig.sensor("ir"), working_range_m=(0.5, 9.0))
    rng = np.random.default_rng([seed, 23])
    frames, truth = [], []
    for i, c in enumerate(_positions(s, rng, 12)):
        frames.append(
            (i, capture.render_frame(s, c, R, rng=rng, gain=float(rng.uniform(1.8, 2.6))))
        )
        truth.append(float(np.linalg.norm(c)))
    sigma, n = sensor_clip_blur_px(s, frames, R, detector="hough")
    assert sigma is not None and n >= 10 and abs(sigma - LOOKS[Modality.IR].blur_sigma_px) < 0.3
    pooled = DetectConfig(clip_blur_px={Modality.IR: sigma}, clip_blur_estimated=True)
    off = DetectConfig(clip_estimate_blur=False)
    err: dict[int, list[float]] = {id(pooled): [], id(off): []}
    for (i, img), dist in zip(frames, truth, strict=True):
        for cfg in (pooled, off):
            o = detect_frame(s, img, R, detector="hough", seed=i, config=cfg)
            assert o.detected and o.centre_m is not None and o.rim_clipped, o.detail
            err[id(cfg)].append(abs(100.0 * (float(np.linalg.norm(o.centre_m)) / dist - 1.0)))
    assert np.median(err[id(pooled)]) < 0.8 * np.median(err[id(off)]), err


def test_log_first_pass_is_the_same_for_any_worker_count(lab_rig: Rig, tmp_path: Path) -> None:
    """``detect_log`` estimates the overexposed IR camera's blur once from the log's
    start and writes it into the centres log's rig (the sensor's ``detect:`` block) and
    summary; 1 and 2 workers give the same centres log."""
    from ballcal.schemas import open_log
    from tests.conftest import centres_log_content

    log = tmp_path / "over.mcap"
    capture.simulate(
        lab_rig, log, frames=40, seed=4, faults=capture.FaultSpec(exposure={"ir": 2.2})
    )
    one = detect_log(log, tmp_path / "one.centres.mcap", detector="hough", workers=1)
    two = detect_log(log, tmp_path / "two.centres.mcap", detector="hough", workers=2)
    sigma = one.sensors["ir"].clip_blur_px
    assert sigma is not None and 0.3 < sigma < 1.2, sigma
    assert all(one.sensors[n].clip_blur_px is None for n in ("rgb", "mono", "depth"))
    assert one.sensors["ir"].rim_clipped == one.sensors["ir"].detections > 0
    assert f"estimated from the log: {sigma:g} px" in one.describe()
    rig = open_log(tmp_path / "one.centres.mcap").require_rig()
    assert rig.sensor("ir").detect["clip_blur_px"] == sigma
    assert two.sensors["ir"].clip_blur_px == sigma
    assert centres_log_content(tmp_path / "one.centres.mcap") == centres_log_content(
        tmp_path / "two.centres.mcap"
    )
