"""Detection accuracy against simulator ground truth, per modality, detector, distance and
clutter level.

Each cell renders independent frames of a lab4 sensor (``capture.render_frame``: exact
sphere projection through the lens model, shading, noise, blur, JPEG not applied) with
the ball at the given range and a random direction such that the whole ball is in view
and unoccluded, and detects it from scratch (no tracking: the worst case). The working
range is widened to 0.5–9 m so 8 m is searched.

Visibility rule: a candidate centre is skipped (and another drawn) unless every pixel the
ball touches sees it in front of the static scene — the ball's ray-traced layer
(``capture.ball_layer``: its depth along each pixel's ray) is nearer than the scene's
background depth (``Scene.background(sensor).z_m``) on every pixel it covers, the same
test ``render_frame`` uses to composite the ball. The room of ``Scene.default`` (the one
``render_frame`` renders by default, passed to it explicitly here) has a floor 1.3 m
below and a back wall 8 m ahead, so at 5–8 m a random direction can put the ball (partly)
under the floor or behind the wall; those frames showed no ball (or a cut one) and were
counted as misses before. The number of skipped candidates is printed at the end
(fully hidden / partly hidden).

Per cell:

* ``recall``: detected with a 3D centre error < 5 % of the range;
* ``vis rec``: the same over the frames whose rim is visible over ≥ 210° without a gap
  (:func:`rim_visible_deg`: a step of ≥ 8 grey levels across the rim in the noise-free
  rendering), and ``hid`` the number of frames that are not — a shaded ball's dark side
  against a background of its grey can be invisible, which no detector can see;
* ``false``: detected but wrong (error ≥ 5 %), plus detections on frames without a ball;
* ``med %``: median 3D centre error as a percentage of the range; ``med mm`` the same in mm;
  ``range %``: median signed range error (positive: too far).

``--why``: for every ball frame that is not a correct detection, from the trace of its
detection (``detect_frame(..., trace=)``): whether a candidate tried (the tracker's, the
model's at the ``auto`` confidence, Hough's) was near the true circle (centre within
0.35 r, radius within 30 %), and if so how the nearest one ended: the reason and the
check or step of its last rejection (numbers stripped) with the repairs tried, or that
it passed but another candidate won.

``--score-log CAPTURE CENTRES`` (repeatable) instead scores a whole log: the centres
``ballcal detect`` wrote for a simulated capture log against the capture's ground truth
(``/ground_truth/ball`` at each image's true time, the message's publish time), per
sensor: frames with the whole ball in the image (``capture.whole_ball_visible``, the
rig's working range; ``whole``), of those the frames where the static scene hides no
part of the ball (``clear``: the scene rebuilt from the parameters ``ballcal simulate``
records in the log's metadata, e.g. an occluding pole, and the visibility rule above;
``-`` for a log without them) and the correct detections on those (``ok clr``), correct
detections on the ``whole`` frames (3D error < 5 % of the range), false detections
(error ≥ 5 %, on any frame), detections > 1 % off, the median error (mm, % of range)
of the correct ones and the median of eᵀC⁻¹e over them (``nees``: e the error, C the
reported covariance; 2.37 for a calibrated 3D covariance).

``--empty-scenes N`` instead counts false detections on ball-less frames of N other
rooms per clutter level (``Scene.default`` seeds 1000…, ``--frames`` noise draws each):
the cells' own ball-less frames are noise draws of one room. ``--dump DIR`` writes every
missed ball frame (and, with ``--empty-scenes``, every false detection) as PNG;
``--list-false`` with ``--score-log`` lists each false detection of a log.

``--classes [LIST]`` instead measures the real-footage failure classes (issue 20), each
rendered by the simulator with its ground truth: ``plain`` (the reference: moderate
clutter, no holder), ``stick`` and ``hand`` (``capture.Holder``: a holder attached to
the ball and crossing its rim, drawn per frame: down, tilted ±40° towards/away from the
camera, swung ±45°), ``textured`` (``Scene(backdrop="textured")``: checkerboards,
stripes and people right behind the ball), ``overexposed`` (exposure gain 1.8–2.6,
clipped channels; not depth), ``large_border`` (image radius 60–120 px, at most 0.35 ×
the image's short side, the rim 2.5–12 px from a random image border) and ``bleed``
(depth only: 3–5 px structured-light edge bleeding, ``render_frame(depth_bleed_px=)``).
Ranges 1–4 m (``large_border``: the range of its radius), ``--frames`` ball frames and
half as many ball-less frames (the holder alone, the same scene and exposure) per seed
and sensor, seeds ``--seed`` … ``--seed`` + ``--seeds`` − 1, JPEG q90 for rgb/mono/ir
(as the recorder writes them), ``auto`` detector without tracking. Per class and sensor:
``frames``: whole-ball frames (the whole ball inside the image and not hidden by the
static scene; a holder may cover part of it) whose rim is visible over ≥ 210° in the
class's noise-free rendering (:func:`rim_visible_in`; ``hid``: those where it is not —
e.g. an overexposed ball clipped white in front of a wall clipped white: no camera sees
it); ``recall``: of those, detected with a 3D error < 5 % of the range; ``false``:
detections ≥ 5 % off plus detections on ball-less frames, over all frames; ``|rng|
med`` / ``p95`` / ``max``: the absolute range error of the correct detections, % of the
range; ``med mm``: their median 3D error.

``--clip-pass N`` (``--classes``, default 16): per simulated log (class, sensor, seed)
and grey camera without a ``clip_blur_px``, the lens blur of the clipped-edge model is
estimated jointly over the first N clipped balls of the log's frames
(:func:`detect.clipped.sensor_clip_blur_px`) and the log detected with it, as ``ballcal
detect``'s first pass does (:func:`detect.log.estimate_clip_blurs`); 0: each frame
estimates its own (``detect_frame`` alone).

``--set FIELD=VALUE`` (repeatable) overrides a numeric or boolean (``true`` /
``false``) ``DetectConfig`` field (a per-modality one as ``MOD:X,MOD:X``) and
``--edge-model ir:5.5,mono:5.5`` its ``edge_model``, to measure a change of threshold
without editing the code.

Usage: ``.venv/bin/python bench/detect_accuracy.py [--frames 12] [--quick] [--why]
[--classes stick,hand --seeds 5]
[--sensors ir,rgb] [--clutter moderate] [--detectors auto] [--no-edge-model]
[--jpeg 90] [--set max_rms_px=0.3] [--score-log run.mcap run.centres.mcap]``
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import re
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ballcal import capture
from ballcal.detect import (
    DetectConfig,
    DetectError,
    PerModality,
    StageEvent,
    default_model_path,
    detect_frame,
    load_model,
    parse_detect_config,
)
from ballcal.schemas import load_rig
from ballcal.schemas.gen import ballcal_pb2 as pb

REPO = Path(__file__).resolve().parent.parent
R = 0.12
VISIBLE_ARC_DEG = 210.0
"""Frames whose rim is visible (see :func:`rim_visible_deg`) over at least this arc count
for ``vis rec``; the detector itself rejects silhouettes seen over less (a 150° gap)."""


def hidden_fraction(s: Any, scene: Any, c: Any, radius_m: float = R) -> float:
    """Fraction of the ball's image (coverage-weighted) that the static scene hides:
    pixels where the scene's depth is nearer than the ball's surface on that ray."""
    lay = capture.ball_layer(s, c, radius_m)
    if lay is None:
        return 1.0
    h, w = lay.shape
    z_bg = scene.background(s).z_m[lay.y0 : lay.y0 + h, lay.x0 : lay.x0 + w]
    cov = lay.coverage
    total = float(cov.sum())
    if total <= 0:
        return 1.0
    return float(cov[lay.z_m >= z_bg].sum()) / total


def centres_at(
    s: Any,
    dist_m: float,
    n: int,
    rng: np.random.Generator,
    scene: Any,
    skipped: collections.Counter[str] | None = None,
) -> list[Any]:
    """``n`` ball centres (sensor frame) at range ``dist_m``, whole ball inside the image
    and not hidden, even partly, by ``scene`` (see the module docstring). Skipped
    candidates are counted in ``skipped`` (keys ``"full"`` / ``"partial"``)."""
    k = s.camera_matrix
    out = []
    tries = 0
    while len(out) < n and tries < 5000:
        tries += 1
        u = rng.uniform(0, s.width_px)
        v = rng.uniform(0, s.height_px)
        ray = np.array([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], 1.0])
        c = dist_m * ray / np.linalg.norm(ray)
        pts = capture.sphere_rim_points(c, R, 24)
        px = capture.project_points(s, pts)
        if (
            np.all(np.isfinite(px))
            and px[:, 0].min() > 3
            and px[:, 1].min() > 3
            and px[:, 0].max() < s.width_px - 4
            and px[:, 1].max() < s.height_px - 4
        ):
            hid = hidden_fraction(s, scene, c)
            if hid > 0.0:
                if skipped is not None:
                    skipped["full" if hid >= 1.0 else "partial"] += 1
                continue
            out.append(c)
    return out


RIM_STEP_GREY = 8.0
"""A rim point is visible when the noise-free image differs by at least this many grey
levels (4 × the mono/rgb noise σ) just inside (0.85 r) and just outside (1.15 r) it."""


def rim_visible_deg(s: Any, scene: Any, c: Any) -> float:
    """The largest arc (degrees) of the ball's rim that is visible without a gap, i.e.
    360° minus the longest run of rim angles where the noise-free rendering shows no step
    of ``RIM_STEP_GREY`` grey levels across the rim (a shaded ball's dark side against a
    background of the same grey). Depth sensors: always 360."""
    import cv2

    if s.modality == "depth":
        return 360.0
    img = capture.render_frame(s, c, R, rng=np.random.default_rng(0), scene=scene, noise=False)
    f = img.astype(np.float32)
    tx, ty, tr = true_circle(s, c)
    phi = np.radians(np.arange(0.0, 360.0, 2.0))
    cos, sin = np.cos(phi), np.sin(phi)

    def at(k: float) -> Any:
        mx = (tx + k * tr * cos).astype(np.float32).reshape(1, -1)
        my = (ty + k * tr * sin).astype(np.float32).reshape(1, -1)
        out = cv2.remap(f, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return out.reshape(phi.size, -1)

    step = np.linalg.norm(at(0.85) - at(1.15), axis=1)
    seen = step >= RIM_STEP_GREY
    if seen.all():
        return 360.0
    if not seen.any():
        return 0.0
    # longest run of unseen angles, wrapping round
    run, longest = 0, 0
    for v in np.concatenate([seen, seen]):
        run = 0 if v else run + 1
        longest = max(longest, run)
    return float(360.0 - 2.0 * min(longest, int(phi.size)))


def _viewable(img: Any) -> Any:
    """A frame as 8-bit BGR for cv2.imwrite (depth millimetres scaled to its maximum)."""
    import cv2

    if img.dtype != np.uint8:
        img = np.clip(img.astype(np.float64) / max(float(img.max()), 1.0) * 255, 0, 255)
        img = img.astype(np.uint8)
    return img[..., ::-1].copy() if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)


def dump_frame(out_dir: Path, s: Any, img: Any, c: Any, stem: str) -> None:
    """Write a missed frame and a 4x nearest-neighbour crop round its true circle."""
    import cv2

    out_dir.mkdir(parents=True, exist_ok=True)
    u, v, r = true_circle(s, c)
    bgr = _viewable(img)
    name = f"{s.name}_{stem}_c{c[0]:+.3f}{c[1]:+.3f}{c[2]:+.3f}"
    cv2.imwrite(str(out_dir / f"{name}.png"), bgr)
    pad = int(1.6 * r) + 4
    x0, y0 = max(int(u) - pad, 0), max(int(v) - pad, 0)
    crop = bgr[y0 : int(v) + pad, x0 : int(u) + pad]
    big = cv2.resize(crop, None, fx=4, fy=4, interpolation=cv2.INTER_NEAREST)
    cv2.imwrite(str(out_dir / f"{name}_crop.png"), big)


def dump_false(out_dir: Path, s: Any, img: Any, o: Any, stem: str) -> None:
    """Write a ball-less frame with a detection, the detected circle drawn in red."""
    import cv2

    out_dir.mkdir(parents=True, exist_ok=True)
    bgr = _viewable(img)
    c = o.circle
    cv2.circle(bgr, (round(c.cx), round(c.cy)), round(c.r) + 3, (0, 0, 255), 1)
    cv2.imwrite(str(out_dir / f"{s.name}_{stem}_false.png"), bgr)


def true_circle(s: Any, c: Any) -> tuple[float, float, float]:
    """The ball's image circle (distorted px): a circle through its projected rim."""
    from ballcal.detect.refine import fit_circle

    return fit_circle(capture.project_points(s, capture.sphere_rim_points(c, R, 180)))


def diagnose(s: Any, c: Any, events: list[StageEvent]) -> str:
    """Why a ball frame was missed, from the trace of its detection (see the module
    docstring): the tried candidate nearest the true circle and how it ended."""
    from ballcal.detect import reason_name

    tx, ty, tr = true_circle(s, c)
    near = [
        (float(np.hypot(e.circle.cx - tx, e.circle.cy - ty)) / tr, e)
        for e in events
        if e.stage == "candidates"
        and e.circle is not None
        and np.hypot(e.circle.cx - tx, e.circle.cy - ty) < 0.35 * tr
        and abs(e.circle.r / tr - 1.0) < 0.3
    ]
    if not near:
        return "no coarse candidate near the ball was tried"
    _, first = min(near, key=lambda t: t[0])
    src = first.name
    mine = [e for e in events if e.candidate == first.candidate and e.stage != "candidates"]
    accepted = [e for e in mine if e.name == "accepted" and e.centre_m is not None]
    if accepted and accepted[-1].centre_m is not None:
        err = float(np.linalg.norm(accepted[-1].centre_m - c))
        ok = "right" if err < 0.05 * float(np.linalg.norm(c)) else "wrong"
        return f"{src} candidate passes ({ok} centre); another candidate won"
    rejected = [e for e in mine if e.reason != pb.REJECT_NONE]
    if not rejected:
        return f"{src} candidate: no rejection traced"
    last = rejected[-1]
    repairs = sorted({e.name for e in mine if e.stage == "repair"})
    tried = f" (repairs tried: {', '.join(repairs)})" if repairs else ""
    detail = re.sub(r"-?\d+(\.\d+)?", "#", last.detail)
    return f"{src} candidate rejected: {reason_name(last.reason)} at {last.name}: {detail}{tried}"


def empty_scenes(
    rig: Any, args: Any, clutters: list[str], detectors: list[str], model: Any, cfg: Any, jpeg: Any
) -> list[str]:
    """``--empty-scenes``: table rows of false detections on ball-less frames, per sensor,
    detector and clutter level, over ``args.empty_scenes`` rooms (``Scene.default`` with
    seeds 1000, 1001, ...: other boxes, posters and textures) × ``args.frames`` noise
    draws each."""
    rows = [
        f"false detections without a ball: {args.empty_scenes} rooms x {args.frames} frames",
        f"{'sensor':<6} {'detector':<8} {'clutter':<9} {'frames':>7} {'false':>6} {'rate':>7}",
    ]
    t0 = time.perf_counter()
    for s0 in rig.sensors:
        if args.sensors and s0.name not in args.sensors.split(","):
            continue
        s = dataclasses.replace(s0, working_range_m=(0.5, 9.0))
        hint = rig.ball.colour_hint_rgb if s.modality == "rgb" else None
        for clutter in clutters:
            counts = dict.fromkeys(detectors, 0)
            n = 0
            for k in range(args.empty_scenes):
                scene = capture.Scene.default(clutter=clutter, seed=1000 + k)
                rng = np.random.default_rng([args.seed, k])
                for i in range(args.frames):
                    img = jpeg(
                        s,
                        capture.render_frame(
                            s, [0, 0, 2.0], R, rng=rng, scene=scene, visible=False
                        ),
                    )
                    n += 1
                    for det in detectors:
                        o = detect_frame(
                            s, img, R, detector=det, model=model, hint_rgb=hint, seed=i, config=cfg
                        )
                        counts[det] += int(o.detected)
                        if o.detected and args.dump is not None:
                            dump_false(args.dump, s, img, o, f"{det}_{clutter}_room{1000 + k}_{i}")
            for det in detectors:
                rows.append(
                    f"{s.name:<6} {det:<8} {clutter:<9} {n:>7d} {counts[det]:>6d} "
                    f"{counts[det] / max(n, 1):>7.2%}"
                )
    rows.append(f"({time.perf_counter() - t0:.0f} s)")
    return rows


def score_log(capture_path: str, centres_path: str, list_false: bool = False) -> list[str]:
    """Table rows scoring ``ballcal detect``'s centres against the capture's ground truth
    (see the module docstring)."""
    from ballcal.schemas import open_log, topics

    cap = open_log(capture_path)
    rig = cap.require_rig()
    meta = cap.metadata.get("ballcal.log", {})
    scene = None
    if "clutter" in meta:  # logs of `ballcal simulate` record their scene
        scene = capture.Scene.for_rig(
            rig,
            clutter=meta["clutter"],
            seed=int(meta["seed"]),
            distractors=int(meta.get("distractors", "0")),
            occluders=int(meta.get("occluders", "0")),
            backdrop=meta.get("background", "plain"),
        )
    gt = {
        m.log_time_ns: np.array(m.message.centre_ref_m)
        for m in cap.messages(topics=[topics.GROUND_TRUTH_BALL])
    }
    cen = open_log(centres_path)
    rows = []
    for s in rig.sensors:
        if not s.modality.is_camera or s.ref_from_sensor is None:
            continue
        true_ns = [m.publish_time_ns for m in cap.messages(topics=[s.topics.image])]
        obs = [m.message for m in cen.messages(topics=[s.topics.ball])]
        if not obs:
            continue
        inv = np.linalg.inv(s.ref_from_sensor.matrix)
        truth_ref = np.array([gt[t] for t in true_ns])
        whole = capture.whole_ball_visible(s, truth_ref, rig.ball.radius_m)
        truth = truth_ref @ inv[:3, :3].T + inv[:3, 3]
        # whole in the image and not hidden, even partly, by the scene (-1: unknown)
        clear = (
            np.array(
                [
                    bool(w) and hidden_fraction(s, scene, c, rig.ball.radius_m) <= 0.0
                    for w, c in zip(whole, truth, strict=True)
                ]
            )
            if scene is not None
            else None
        )
        ok_clear = 0
        false_rows: list[str] = []
        ok, false, off1, det = 0, 0, 0, 0
        mm, rel, nees = [], [], []
        for o in obs:
            if not o.detected:
                continue
            det += 1
            c = truth[o.frame_index]
            d = float(np.linalg.norm(c))
            e = float(np.linalg.norm(np.array(o.centre_m) - c))
            off1 += int(e >= 0.01 * d)
            if e >= 0.05 * d:
                false += 1
                if list_false:
                    rng_pct = 100 * (float(np.linalg.norm(o.centre_m)) / d - 1)
                    false_rows.append(
                        f"  false: {s.name} frame {o.frame_index}: {100 * e / d:.1f} % off "
                        f"(range {rng_pct:+.1f} %), circle r={o.radius_px:.1f} px"
                    )
            elif whole[o.frame_index]:
                ok += 1
                ok_clear += int(clear is not None and bool(clear[o.frame_index]))
                mm.append(e * 1e3)
                rel.append(100 * e / d)
                if len(o.covariance_m2) == 9:
                    dv = np.array(o.centre_m) - c
                    cov = np.array(o.covariance_m2).reshape(3, 3)
                    nees.append(float(dv @ np.linalg.solve(cov, dv)))
        med = f"{np.median(mm):7.2f} {np.median(rel):7.3f}" if mm else f"{'-':>7} {'-':>7}"
        med += f" {np.median(nees):6.2f}" if nees else f" {'-':>6}"
        clear_cols = (
            f"{int(clear.sum()):>6} {ok_clear:>6}" if clear is not None else f"{'-':>6} {'-':>6}"
        )
        rows.append(
            f"{Path(capture_path).name:<24} {s.name:<6} {len(obs):>6} {int(whole.sum()):>6} "
            f"{clear_cols} {det:>6} {ok:>6} {false:>6} {off1:>6} {med}"
        )
        rows += false_rows
    return rows


CLASSES = ("plain", "stick", "hand", "textured", "overexposed", "large_border", "bleed")
"""The real-footage failure classes of ``--classes`` (see the module docstring)."""


def _whole_clear(s: Any, c: Any, scene: Any, margin_px: float) -> bool:
    """The whole ball inside the image by ``margin_px`` and not hidden by ``scene``."""
    px = capture.project_points(s, capture.sphere_rim_points(c, R, 48))
    if not np.all(np.isfinite(px)):
        return False
    lo = margin_px - 0.5
    if px[:, 0].min() < lo or px[:, 1].min() < lo:
        return False
    if (
        px[:, 0].max() > s.width_px - 0.5 - margin_px
        or px[:, 1].max() > s.height_px - 0.5 - margin_px
    ):
        return False
    return hidden_fraction(s, scene, c) <= 0.0


def _ray(s: Any, u: float, v: float) -> Any:
    x, y, _ok = capture.undistort_pixels(s, np.array([u]), np.array([v]))
    ray = np.array([float(x[0]), float(y[0]), 1.0])
    return ray / np.linalg.norm(ray)


def class_centre(s: Any, cls: str, rng: np.random.Generator, scene: Any) -> Any:
    """A ball centre (sensor frame, m) for one frame of class ``cls``: 1–4 m anywhere in
    the image, or (``large_border``) 60–120 px radius with its rim 2.5–12 px from a
    random border; the whole ball in view and not hidden by the scene."""
    f = float(s.camera_matrix[0, 0])
    for _ in range(2000):
        if cls == "large_border":
            r_max = min(120.0, 0.35 * min(s.width_px, s.height_px))
            if s.modality == "depth":  # the near surface inside the sensor's range
                r_max = min(r_max, f * R / (s.working_range_m[0] + R + 0.05))
            r_px = float(rng.uniform(60.0, r_max))
            dist = f * R / r_px
            gap = float(rng.uniform(2.5, 12.0))
            side = int(rng.integers(4))
            along = float(
                rng.uniform(r_px + 3, (s.width_px if side >= 2 else s.height_px) - r_px - 3)
            )
            u, v = (gap + r_px, along) if side == 0 else (s.width_px - 1 - gap - r_px, along)
            if side >= 2:
                u, v = along, (gap + r_px if side == 2 else s.height_px - 1 - gap - r_px)
            c = dist * _ray(s, u, v)
            for _it in range(4):  # move the rim to the drawn gap (distortion, off-axis)
                px = capture.project_points(s, capture.sphere_rim_points(c, R, 48))
                if not np.all(np.isfinite(px)):
                    break
                if side == 0:
                    u += gap - (px[:, 0].min() + 0.5)
                elif side == 1:
                    u += (s.width_px - 0.5 - gap) - px[:, 0].max()
                elif side == 2:
                    v += gap - (px[:, 1].min() + 0.5)
                else:
                    v += (s.height_px - 0.5 - gap) - px[:, 1].max()
                c = dist * _ray(s, u, v)
            if _whole_clear(s, c, scene, 2.0):
                return c
            continue
        dist = float(rng.uniform(1.0, 4.0))
        c = dist * _ray(s, rng.uniform(0, s.width_px), rng.uniform(0, s.height_px))
        if _whole_clear(s, c, scene, 4.0):
            return c
    raise RuntimeError(f"{s.name}: no ball position for class {cls}")


def class_params(s: Any, cls: str, c: Any, rng: np.random.Generator) -> dict[str, Any]:
    """The class's rendering options for one frame: ``holder`` (drawn per frame: down
    the sensor's gravity, towards/away from the camera), ``gain``, ``depth_bleed_px``."""
    holder = None
    if cls in ("stick", "hand"):
        down = capture.sensor_from_ref_matrix(s)[:3, :3] @ np.array([0.0, 1.0, 0.0])
        holder = capture.Holder.random(
            cls, rng, down=down, towards_camera=-np.asarray(c) / np.linalg.norm(c)
        )
    return {
        "holder": holder,
        "gain": float(rng.uniform(1.8, 2.6)) if cls == "overexposed" else 1.0,
        "depth_bleed_px": int(rng.integers(3, 6)) if cls == "bleed" else 0,
    }


def class_render(
    s: Any,
    c: Any,
    rng: np.random.Generator,
    scene: Any,
    params: dict[str, Any],
    *,
    visible: bool = True,
    noise: bool = True,
) -> Any:
    """Render one frame with the ball at ``c`` and the class's ``params`` (``visible``
    False: the ball left out, its holder kept). JPEG q90 for rgb/mono/ir with noise."""
    from ballcal.schemas.messages import compressed_image, decode_image

    img = capture.render_frame(
        s, c, R, rng=rng, scene=scene, visible=visible, noise=noise, **params
    )
    if s.modality == "depth" or not noise:
        return img
    return decode_image(compressed_image(img, s.frame_id, 0, quality=90))


def rim_visible_in(s: Any, img: Any, c: Any) -> float:
    """:func:`rim_visible_deg` on a given noise-free rendering ``img``."""
    import cv2

    if s.modality == "depth":
        return 360.0
    f = img.astype(np.float32)
    tx, ty, tr = true_circle(s, c)
    phi = np.radians(np.arange(0.0, 360.0, 2.0))

    def at(k: float) -> Any:
        mx = (tx + k * tr * np.cos(phi)).astype(np.float32).reshape(1, -1)
        my = (ty + k * tr * np.sin(phi)).astype(np.float32).reshape(1, -1)
        out = cv2.remap(f, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return out.reshape(phi.size, -1)

    seen = np.linalg.norm(at(0.85) - at(1.15), axis=1) >= RIM_STEP_GREY
    if seen.all():
        return 360.0
    if not seen.any():
        return 0.0
    run, longest = 0, 0
    for v in np.concatenate([seen, seen]):
        run = 0 if v else run + 1
        longest = max(longest, run)
    return float(360.0 - 2.0 * min(longest, int(phi.size)))


def seed_config(s: Any, frames: list[Any], model: Any, cfg: Any, clip_pass: int) -> Any:
    """The config one simulated log of a grey camera is detected with under
    ``--clip-pass``: the camera's lens blur for the clipped-edge model estimated by a
    first pass over the log's frames (:func:`detect.clipped.sensor_clip_blur_px`, at most
    ``clip_pass`` clipped balls), where the config gives none; ``cfg`` as it is
    otherwise (``clip_pass`` 0, other modalities, no estimate). As ``ballcal detect``'s
    first pass, which reads the log's first 256 frames (these logs have fewer)."""
    from ballcal.detect.clipped import sensor_clip_blur_px
    from ballcal.schemas.rig import Modality

    base = cfg or DetectConfig()
    mod = Modality(s.modality)
    if clip_pass <= 0 or mod not in (Modality.MONO, Modality.IR):
        return cfg
    if base.clip_blur_px.get(mod) is not None or not base.clip_estimate_blur:
        return cfg
    sigma, _n = sensor_clip_blur_px(
        s,
        [(i, img) for i, _c, _p, img in frames],
        R,
        model=model,
        config=base,
        max_balls=clip_pass,
    )
    if sigma is None:
        return cfg
    values = dict(base.clip_blur_px)
    values[mod] = sigma
    return dataclasses.replace(base, clip_blur_px=PerModality(values), clip_blur_estimated=True)


def class_rows(rig: Any, args: Any, classes: list[str], model: Any, cfg: Any) -> list[str]:
    """``--classes``: one row per class and sensor (see the module docstring)."""
    seeds = list(range(args.seed, args.seed + args.seeds))
    rows = [
        f"real-footage classes vs simulator ground truth, lab4 sensors, {args.frames} ball + "
        f"{max(args.frames // 2, 1)} ball-less frames per seed, seeds {seeds[0]}-{seeds[-1]}, "
        "auto, no tracking",
        f"{'class':<13} {'sensor':<6} {'frames':>6} {'hid':>4} {'recall':>7} {'false':>9} "
        f"{'|rng| med':>9} {'p95':>6} {'max':>6} {'med mm':>7}",
    ]
    print("\n".join(rows), flush=True)
    scenes = {
        "textured": capture.Scene.default(backdrop="textured"),
        "other": capture.Scene.default(),
    }
    for cls in classes:
        scene = scenes["textured" if cls == "textured" else "other"]
        for s0 in rig.sensors:
            if args.sensors and s0.name not in args.sensors.split(","):
                continue
            depth = s0.modality == "depth"
            if (cls == "overexposed" and depth) or (cls == "bleed" and not depth):
                continue
            s = dataclasses.replace(s0, working_range_m=(0.5, 9.0))
            hint = rig.ball.colour_hint_rgb if s.modality == "rgb" else None
            n_ball = n_ok = n_wrong = n_empty = n_empty_det = n_hid = 0
            rng_err: list[float] = []
            mm: list[float] = []
            for seed in seeds:
                rng = np.random.default_rng([seed, CLASSES.index(cls), s.width_px])
                frames = []
                for i in range(args.frames + max(args.frames // 2, 1)):
                    c = class_centre(s, cls, rng, scene)
                    params = class_params(s, cls, c, rng)
                    img = class_render(s, c, rng, scene, params, visible=i < args.frames)
                    frames.append((i, c, params, img))
                cfg_seed = seed_config(s, frames, model, cfg, args.clip_pass)
                for i, c, params, img in frames:
                    ball = i < args.frames
                    o = detect_frame(
                        s,
                        img,
                        R,
                        detector="auto",
                        model=model,
                        hint_rgb=hint,
                        seed=i,
                        config=cfg_seed,
                    )
                    if not ball:
                        n_empty += 1
                        n_empty_det += int(o.detected)
                        if o.detected and args.dump is not None:
                            dump_false(args.dump, s, img, o, f"{cls}_s{seed}_{i}")
                        if o.detected and args.why:
                            print(
                                f"  false {cls} {s.name} seed {seed} frame {i} (no ball): "
                                f"{o.circle}",
                                flush=True,
                            )
                        continue
                    dist = float(np.linalg.norm(c))
                    clean = class_render(s, c, np.random.default_rng(0), scene, params, noise=False)
                    if rim_visible_in(s, clean, c) < VISIBLE_ARC_DEG:
                        n_hid += 1  # no camera sees this rim: not counted
                        n_wrong += int(
                            o.detected
                            and o.centre_m is not None
                            and float(np.linalg.norm(o.centre_m - c)) >= 0.05 * dist
                        )
                        continue
                    n_ball += 1
                    e = (
                        float(np.linalg.norm(o.centre_m - c))
                        if o.detected and o.centre_m is not None
                        else np.inf
                    )
                    if e < 0.05 * dist and o.centre_m is not None:
                        n_ok += 1
                        rng_err.append(abs(100 * (float(np.linalg.norm(o.centre_m)) / dist - 1)))
                        mm.append(e * 1e3)
                    else:
                        n_wrong += int(o.detected)
                        if args.dump is not None:
                            dump_frame(args.dump, s, img, c, f"{cls}_s{seed}_{i}")
                        if args.why:
                            print(
                                f"  miss {cls} {s.name} seed {seed} frame {i} "
                                f"({dist:.2f} m): {o.detail or 'wrong centre'}",
                                flush=True,
                            )
            n_false = n_wrong + n_empty_det
            err = np.array(rng_err)
            stats = (
                f"{np.median(err):9.3f} {np.percentile(err, 95):6.3f} {err.max():6.3f} "
                f"{np.median(mm):7.2f}"
                if err.size
                else f"{'-':>9} {'-':>6} {'-':>6} {'-':>7}"
            )
            rows.append(
                f"{cls:<13} {s.name:<6} {n_ball:>6} {n_hid:>4} {n_ok / max(n_ball, 1):>7.1%} "
                f"{n_false:>3} {n_false / max(n_ball + n_hid + n_empty, 1):>5.1%} {stats}"
            )
            print(rows[-1], flush=True)
    return rows


def main(argv: list[str] | None = None) -> int:
    import cv2

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=12, help="frames per cell")
    p.add_argument("--quick", action="store_true", help="moderate clutter only, 3 distances")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sensors", default="", help="comma-separated sensor names (default all)")
    p.add_argument("--clutter", default="", help="comma-separated clutter levels")
    p.add_argument("--detectors", default="", help="comma-separated: hough, auto")
    p.add_argument("--no-edge-model", action="store_true", help="gradient-peak silhouettes only")
    p.add_argument("--why", action="store_true", help="diagnose every missed ball frame")
    p.add_argument(
        "--list-false",
        action="store_true",
        help="with --score-log: list every false detection (frame, error, range error)",
    )
    p.add_argument(
        "--empty-scenes",
        type=int,
        default=0,
        metavar="N",
        help="instead: false detections on ball-less frames of N other rooms per clutter "
        "level (Scene.default seeds 1000..; --frames noise draws each)",
    )
    p.add_argument(
        "--dump",
        type=Path,
        default=None,
        metavar="DIR",
        help="write every missed ball frame to DIR as PNG (frame and a 4x crop round the "
        "true circle) with its ground-truth centre in the name",
    )
    p.add_argument(
        "--edge-model",
        default=None,
        metavar="MOD:PX,...",
        help="DetectConfig.edge_model as modality:min-radius pairs, e.g. ir:5.5,mono:5.5",
    )
    p.add_argument(
        "--limb-correction",
        default=None,
        metavar="MOD[:PX],...",
        help="DetectConfig.limb_correction as modality[:min-radius] pairs, e.g. mono:14",
    )
    p.add_argument(
        "--clip-pass",
        type=int,
        default=16,
        metavar="N",
        help="--classes: per simulated log and grey camera, estimate the lens blur of the "
        "clipped-edge model jointly over the log's first N clipped balls, as ballcal detect "
        "does (16); 0: each frame estimates its own, as detect_frame alone does",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="FIELD=VALUE",
        help="override a DetectConfig field (repeatable), e.g. --set max_arc_gap_deg=200; "
        "per-modality fields as MOD:X,..., e.g. --set max_tangential_gradient=ir:0.1",
    )
    p.add_argument(
        "--jpeg",
        type=int,
        default=0,
        help="encode rgb/mono/ir frames as JPEG of this quality first, as the recorder does",
    )
    p.add_argument(
        "--classes",
        nargs="?",
        const=",".join(CLASSES),
        default=None,
        metavar="LIST",
        help=f"instead: the real-footage failure classes ({', '.join(CLASSES)}; default all)",
    )
    p.add_argument("--seeds", type=int, default=5, help="with --classes: seeds (default 5)")
    p.add_argument(
        "--score-log",
        nargs=2,
        action="append",
        metavar=("CAPTURE", "CENTRES"),
        help="score ballcal detect's centres of a simulated log against its ground truth",
    )
    args = p.parse_args(argv)
    if args.score_log:
        print(
            f"{'log':<24} {'sensor':<6} {'frames':>6} {'whole':>6} {'clear':>6} {'ok clr':>6} "
            f"{'det':>6} {'ok':>6} "
            f"{'false':>6} {'>1%':>6} {'med mm':>7} {'med %':>7} {'nees':>6}"
        )
        for cap_path, cen_path in args.score_log:
            for row in score_log(cap_path, cen_path, list_false=args.list_false):
                print(row, flush=True)
        return 0

    def modality_map(text: str, what: str, default: float | None = None) -> dict[str, float]:
        """``MOD:X,MOD:X`` -> {MOD: X} (``MOD`` alone: ``default``)."""
        out: dict[str, float] = {}
        for item in filter(None, text.split(",")):
            mod, sep, x = item.partition(":")
            try:
                out[mod] = float(x) if sep or default is None else default
            except ValueError:
                p.error(f"{what} {item!r}: expected MODALITY:NUMBER")
        return out

    options: dict[str, Any] = {}
    if args.no_edge_model:
        options["edge_model"] = {}
    if args.edge_model is not None:
        options["edge_model"] = modality_map(args.edge_model, "--edge-model")
    if args.limb_correction is not None:
        options["limb_correction"] = modality_map(args.limb_correction, "--limb-correction", 0.0)
    fields = {f.name: f for f in dataclasses.fields(DetectConfig)}
    default = DetectConfig()
    for item in args.set:
        key, sep, value = item.partition("=")
        current = getattr(default, key, None) if sep and key in fields else None
        if isinstance(current, PerModality):
            options[key] = modality_map(value, "--set")
            continue
        if isinstance(current, bool):
            if value not in ("true", "false"):
                p.error(f"--set {item!r}: expected FIELD=true or FIELD=false")
            options[key] = value == "true"
            continue
        if not isinstance(current, (int, float)):
            p.error(f"--set {item!r}: expected FIELD=NUMBER with a numeric DetectConfig field")
        try:
            options[key] = type(current)(float(value))
        except ValueError:
            p.error(f"--set {item!r}: expected FIELD=NUMBER")
    try:
        cfg = parse_detect_config(options, "bench options")
    except DetectError as exc:
        p.error(str(exc))

    def jpeg(s: Any, img: Any) -> Any:
        """The frame through the recorder's JPEG round trip (``--jpeg``), else as is."""
        if args.jpeg <= 0 or s.modality == "depth":
            return img
        from ballcal.schemas.messages import compressed_image, decode_image

        return decode_image(compressed_image(img, s.frame_id, 0, quality=args.jpeg))

    cv2.setNumThreads(1)
    rig = load_rig(REPO / "rigs" / "lab4.yaml")
    model_path = default_model_path()
    model = load_model(model_path) if model_path is not None else None
    detectors = ["hough"] + (["auto"] if model is not None else [])
    clutters = ["moderate"] if args.quick else ["none", "moderate", "high"]
    if args.clutter:
        clutters = args.clutter.split(",")
    if args.detectors:
        detectors = [d for d in args.detectors.split(",") if d == "hough" or model is not None]
    if args.classes is not None:
        classes = [c for c in args.classes.split(",") if c]
        unknown = [c for c in classes if c not in CLASSES]
        if unknown:
            p.error(
                f"--classes: unknown class(es) {', '.join(unknown)}; expected {', '.join(CLASSES)}"
            )
        t_cls = time.perf_counter()
        class_rows(rig, args, classes, model, cfg)
        print(f"({time.perf_counter() - t_cls:.0f} s)")
        return 0
    if args.empty_scenes > 0:
        for row in empty_scenes(rig, args, clutters, detectors, model, cfg, jpeg):
            print(row, flush=True)
        return 0
    why: dict[tuple[str, str, str], collections.Counter[str]] = {}
    scenes = {c: capture.Scene.default(clutter=c) for c in clutters}
    skipped: dict[tuple[str, str, float], collections.Counter[str]] = {}
    t0 = time.perf_counter()
    print(
        f"detection accuracy vs simulator ground truth, lab4 sensors, {args.frames} frames/cell, "
        "no tracking"
    )
    print(
        f"{'sensor':<6} {'detector':<8} {'clutter':<9} {'range':>6} {'ball px':>7} "
        f"{'recall':>7} {'vis rec':>7} {'hid':>5} {'false':>6} {'med %':>7} {'p90 %':>7} "
        f"{'med mm':>7} {'range %':>8} "
        f"{'ms':>6}"
    )
    for s0 in rig.sensors:
        if args.sensors and s0.name not in args.sensors.split(","):
            continue
        s = dataclasses.replace(s0, working_range_m=(0.5, 9.0))
        if s.modality == "depth":
            dists = [1.0, 2.0, 3.0, 4.0] if not args.quick else [1.0, 2.0, 4.0]
        else:
            dists = [1.0, 2.0, 4.0, 6.0, 8.0] if not args.quick else [2.0, 4.0, 8.0]
        hint = rig.ball.colour_hint_rgb if s.modality == "rgb" else None
        for det in detectors:
            for clutter in clutters:
                rng = np.random.default_rng(args.seed)
                scene = scenes[clutter]
                # frames without a ball: false detections
                empty_false = 0
                for i in range(args.frames):
                    img = jpeg(
                        s,
                        capture.render_frame(
                            s, [0, 0, 2.0], R, rng=rng, scene=scene, visible=False
                        ),
                    )
                    o = detect_frame(
                        s, img, R, detector=det, model=model, hint_rgb=hint, seed=i, config=cfg
                    )
                    empty_false += int(o.detected)
                for dist in dists:
                    sk: collections.Counter[str] = collections.Counter()
                    cs = centres_at(s, dist, args.frames, rng, scene, sk)
                    if det == detectors[0]:
                        skipped[(s.name, clutter, dist)] = sk
                    errs, rel, rng_err, ok, wrong, ms = [], [], [], 0, 0, []
                    n_vis, ok_vis = 0, 0
                    for i, c in enumerate(cs):
                        vis = rim_visible_deg(s, scene, c) >= VISIBLE_ARC_DEG
                        n_vis += int(vis)
                        img = jpeg(s, capture.render_frame(s, c, R, rng=rng, scene=scene))
                        events: list[StageEvent] = []
                        o = detect_frame(
                            s,
                            img,
                            R,
                            detector=det,
                            model=model,
                            hint_rgb=hint,
                            seed=i,
                            config=cfg,
                            trace=events.append if args.why else None,
                        )
                        ms.append(o.elapsed_s * 1e3)
                        e = (
                            float(np.linalg.norm(o.centre_m - c))
                            if o.detected and o.centre_m is not None
                            else np.inf
                        )
                        if o.detected and o.centre_m is not None and e < 0.05 * dist:
                            ok += 1
                            ok_vis += int(vis)
                            errs.append(e * 1e3)
                            rel.append(100 * e / dist)
                            rng_err.append(100 * (float(np.linalg.norm(o.centre_m)) / dist - 1))
                        else:
                            wrong += int(o.detected)
                            if args.dump is not None:
                                dump_frame(args.dump, s, img, c, f"{det}_{clutter}_{dist:.0f}m_{i}")
                            if args.why:
                                key = (s.name, det, clutter)
                                label = diagnose(s, c, events)
                                if not vis:
                                    label = "rim not visible; " + label
                                if o.detected:
                                    label = "wrong detection; " + label
                                why.setdefault(key, collections.Counter())[
                                    f"{dist:.0f}m {label}"
                                ] += 1
                    n = max(len(cs), 1)
                    r_px = s.camera_matrix[0, 0] * R / dist
                    med = f"{np.median(rel):7.3f}" if rel else f"{'-':>7}"
                    p90 = f"{np.percentile(rel, 90):7.3f}" if rel else f"{'-':>7}"
                    mm = f"{np.median(errs):7.2f}" if errs else f"{'-':>7}"
                    rg = f"{np.median(rng_err):+8.3f}" if rng_err else f"{'-':>8}"
                    false = (wrong + empty_false) / (n + args.frames)
                    vis_recall = f"{ok_vis / n_vis:>7.1%}" if n_vis else f"{'-':>7}"
                    print(
                        f"{s.name:<6} {det:<8} {clutter:<9} {dist:>5.1f}m {r_px:>7.1f} "
                        f"{ok / n:>7.1%} {vis_recall} {n - n_vis:>5d} {false:>6.1%} "
                        f"{med} {p90} {mm} {rg} {np.median(ms):>6.1f}",
                        flush=True,
                    )
    for (name, det, clutter), counts in why.items():
        print(f"missed ball frames, {name} {det} {clutter}:")
        for label, k in sorted(counts.items()):
            print(f"  {k:3d}  {label}")
    skip_rows = [(key, sk) for key, sk in skipped.items() if sk]
    n_full = sum(sk["full"] for _, sk in skip_rows)
    n_part = sum(sk["partial"] for _, sk in skip_rows)
    print(
        f"candidate centres skipped because the scene hides the ball: {n_full} fully, "
        f"{n_part} partly (per sensor, clutter, range; the same for every detector)"
    )
    for (name, clutter, dist), sk in skip_rows:
        print(
            f"  {name:<6} {clutter:<9} {dist:>4.1f}m  "
            f"{sk['full']:3d} fully  {sk['partial']:3d} partly"
        )
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
