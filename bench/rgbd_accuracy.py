"""RGB-D as one sensor: centre accuracy of the colour part, the depth part and the fusion,
and calibration accuracy of an rgbd sensor against the same camera declared as two sensors.

**Centres** (default): the ``rgbd`` sensor of ``rigs/lab4_rgbd.yaml`` (640×480, f 525 px,
no distortion; ball radius 0.12 m) renders both streams of independent frames
(``capture.render_frame`` on the colour and the depth view of
``schemas.rgbd_streams``: exact sphere projection, shading, noise; colour JPEG q90 as the
simulator writes it; depth 16UC1 mm with the Kinect-like noise of
``capture.depth_noise_std_m``) with the ball 1–4 m away in a random direction, whole in
view and not hidden by ``Scene.default`` (moderate clutter). Per scene class —
``plain``; ``bleed``: 3–5 px structured-light edge bleeding of the depth stream;
``stick``: a holder attached to the ball, crossing its rim — and per seed, ``--frames``
frames are detected from scratch (``auto`` detector, the shipped model, no tracking) by:

* ``colour``: :func:`detect.detect_frame` on the colour image alone (the cone fit);
* ``depth``: :func:`detect.detect_frame` on the depth image alone (the depth detector:
  its own circle, the sphere fit combined with the depth silhouette);
* ``fused``: :func:`detect.rgbd.detect_rgbd_frame` (the colour circle selects the depth
  pixels; information-form fusion of the colour centre and the depth sphere).

Errors against the true centre, in mm: ``3D`` (the Euclidean error), ``range`` (along the
true line of sight, absolute) and ``across`` (perpendicular to it: the bearing error times
the range). Per class, estimator and range bin (1–2, 2–3, 3–4 m): detections/frames, the
median over all frames of all seeds, the worst seed's median and the 95th percentile of the
3D error; the median range and across errors; ``nees``: the median of eᵀΣ⁻¹e with the
reported covariance (2.37 for a calibrated 3D covariance). ``win %``: frames where the
fused centre is nearer the truth than the part's (the columns of the part rows).

**Calibration** (``--calibration``): per seed, one scene (``capture.Scene.for_rig``, the
``walk`` trajectory planned for lab4_rgbd) is simulated twice with the same ball path:
with lab4_rgbd (the RGB-D camera as one ``rgbd`` sensor) and with the same camera declared
as two sensors at the same pose, a colour camera ``rgbd_colour`` and a depth camera
``rgbd`` (the declaration a registered RGB-D camera needed before). Both logs go through
``replay.pipeline.run_pipeline`` (detect, then the default calibration: the joint solve);
the table gives, per declaration and sensor, the rotation (degrees) and translation (mm)
errors of the calibrated ``ref_from_sensor`` against the simulator's truth, median and
worst over the seeds, and for the two-sensor declaration the error of the estimated
transform between its two streams (the identity by construction).

``--faults`` (e.g. ``depth_scale.rgbd=1.02``: both declarations' depth stream reads 2 %
long) and ``--depth-scale estimate`` (the joint solve estimates it) measure the same with a
depth scale fault.

Usage: ``.venv/bin/python bench/rgbd_accuracy.py [--frames 40] [--seeds 5]
[--classes plain,bleed,stick] [--calibration --cal-frames 200 [--faults
depth_scale.rgbd=1.02 --depth-scale estimate]]``
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ballcal import capture
from ballcal.detect import default_model_path, detect_frame, load_model
from ballcal.detect.rgbd import detect_rgbd_frame
from ballcal.replay.presets import resolve_rig
from ballcal.schemas import load_rig, rgbd_streams
from ballcal.schemas.messages import compressed_image, decode_image

CLASSES = ("plain", "bleed", "stick")
BINS = ((1.0, 2.0), (2.0, 3.0), (3.0, 4.0))
ESTIMATORS = ("colour", "depth", "fused")


def rgbd_sensor() -> tuple[Any, float, tuple[int, int, int] | None]:
    """The rgbd sensor of lab4_rgbd, the ball radius and the colour hint."""
    rig = load_rig(resolve_rig("lab4_rgbd"))
    return rig.sensor("rgbd"), rig.ball.radius_m, rig.ball.colour_hint_rgb


def _hidden(s: Any, scene: Any, c: Any, radius_m: float) -> bool:
    lay = capture.ball_layer(s, c, radius_m)
    if lay is None:
        return True
    h, w = lay.shape
    z_bg = scene.background(s).z_m[lay.y0 : lay.y0 + h, lay.x0 : lay.x0 + w]
    return bool((lay.coverage[lay.z_m >= z_bg] > 0).any())


def draw_centre(s: Any, scene: Any, rng: np.random.Generator, radius_m: float) -> Any:
    """A ball centre (sensor frame, m) 1–4 m away, the whole ball 4 px inside the image and
    not hidden by the scene."""
    k = s.camera_matrix
    for _ in range(5000):
        d = float(rng.uniform(1.0, 4.0))
        u, v = rng.uniform(0, s.width_px), rng.uniform(0, s.height_px)
        ray = np.array([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], 1.0])
        c = d * ray / np.linalg.norm(ray)
        px = capture.project_points(s, capture.sphere_rim_points(c, radius_m, 48))
        if not np.all(np.isfinite(px)):
            continue
        if px[:, 0].min() < 4 or px[:, 1].min() < 4:
            continue
        if px[:, 0].max() > s.width_px - 5 or px[:, 1].max() > s.height_px - 5:
            continue
        if not _hidden(s, scene, c, radius_m):
            return c
    raise RuntimeError("no ball position found")


@dataclasses.dataclass
class Sample:
    cls: str
    seed: int
    frame: int
    truth: Any  # (3,) true centre, sensor frame, m
    est: str
    err: Any  # (3,) estimate - truth, m; None when not detected
    cov: Any = None
    part: str = ""

    @property
    def dist_m(self) -> float:
        """The true range."""
        return float(np.linalg.norm(self.truth))


def centre_samples(classes: list[str], seeds: int, frames: int, seed0: int) -> list[Sample]:
    """Render and detect every frame; one Sample per frame and estimator."""
    s, radius, hint = rgbd_sensor()
    colour_view, depth_view = rgbd_streams(s)
    model_path = default_model_path()
    model = load_model(model_path) if model_path is not None else None
    scene = capture.Scene.default(clutter="moderate")
    out: list[Sample] = []
    for cls in classes:
        for seed in range(seed0, seed0 + seeds):
            rng = np.random.default_rng([seed, 20, CLASSES.index(cls)])
            for i in range(frames):
                c = draw_centre(s, scene, rng, radius)
                holder = None
                if cls == "stick":
                    down = capture.sensor_from_ref_matrix(s)[:3, :3] @ np.array([0.0, 1.0, 0.0])
                    holder = capture.Holder.random(
                        "stick", rng, down=down, towards_camera=-c / np.linalg.norm(c)
                    )
                bleed = int(rng.integers(3, 6)) if cls == "bleed" else 0
                col = capture.render_frame(
                    colour_view, c, radius, rng=rng, scene=scene, colour_rgb=hint, holder=holder
                )
                col = decode_image(compressed_image(col, s.frame_id, 0, quality=90))
                dep = capture.render_frame(
                    depth_view, c, radius, rng=rng, scene=scene, holder=holder, depth_bleed_px=bleed
                )
                fseed = 1000 * seed + i
                obs = {
                    "colour": detect_frame(
                        colour_view, col, radius, model=model, hint_rgb=hint, seed=fseed
                    ),
                    "depth": detect_frame(depth_view, dep, radius, model=model, seed=fseed),
                }
                det = detect_rgbd_frame(s, col, dep, radius, model=model, hint_rgb=hint, seed=fseed)
                obs["fused"] = det.observation
                for est in ESTIMATORS:
                    o = obs[est]
                    ok = o.detected and o.centre_m is not None
                    out.append(
                        Sample(
                            cls,
                            seed,
                            i,
                            c,
                            est,
                            (o.centre_m - c) if ok else None,
                            o.covariance_m2 if ok else None,
                            det.part if est == "fused" else "",
                        )
                    )
    return out


def _split(err: Any, truth_dir: Any) -> tuple[float, float]:
    along = float(err @ truth_dir)
    return abs(along), float(np.linalg.norm(err - along * truth_dir))


def centre_table(samples: list[Sample], classes: list[str], seeds: int) -> list[str]:
    """The centre-accuracy table (markdown)."""
    lines = [
        "| class | range m | estimator | found | 3D med mm | worst seed med | 3D p95 | "
        "range med mm | across med mm | nees | fused nearer % |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for cls in classes:
        for lo, hi in [*BINS, (1.0, 4.0)]:
            cell = [x for x in samples if x.cls == cls and lo <= x.dist_m < hi + 1e-9]
            label = "1-4 (all)" if (lo, hi) == (1.0, 4.0) else f"{lo:g}-{hi:g}"
            fused = {(x.seed, x.frame): x for x in cell if x.est == "fused"}
            for est in ESTIMATORS:
                rows = [x for x in cell if x.est == est]
                got = [x for x in rows if x.err is not None]
                if not got:
                    lines.append(f"| {cls} | {label} | {est} | 0/{len(rows)} | - |")
                    continue
                e3 = np.array([np.linalg.norm(x.err) for x in got]) * 1e3
                per_seed = [
                    float(np.median([np.linalg.norm(x.err) * 1e3 for x in got if x.seed == sd]))
                    for sd in sorted({x.seed for x in got})
                ]
                parts = []
                nees = []
                for x in got:
                    parts.append(_split(x.err, x.truth / x.dist_m))
                    if x.cov is not None:
                        nees.append(float(x.err @ np.linalg.solve(x.cov, x.err)))
                pa = np.array(parts) * 1e3
                win = ""
                if est != "fused":
                    pairs = [(x, fused.get((x.seed, x.frame))) for x in got]
                    pairs = [(a, b) for a, b in pairs if b is not None and b.err is not None]
                    if pairs:
                        w = np.mean(
                            [np.linalg.norm(b.err) < np.linalg.norm(a.err) for a, b in pairs]
                        )
                        win = f"{100 * w:.0f}"
                lines.append(
                    f"| {cls} | {label} | {est} | {len(got)}/{len(rows)} | "
                    f"{np.median(e3):.1f} | {max(per_seed):.1f} | {np.percentile(e3, 95):.1f} | "
                    f"{np.median(pa[:, 0]):.1f} | {np.median(pa[:, 1]):.1f} | "
                    f"{np.median(nees) if nees else float('nan'):.2f} | {win} |"
                )
    return lines


# --------------------------------------------------------------------------- calibration


def two_sensor_rig(rig: Any) -> Any:
    """lab4_rgbd with its rgbd sensor declared as a colour camera ``rgbd_colour`` and a depth
    camera ``rgbd`` at the same pose (same intrinsics and frame rate)."""
    from ballcal.schemas import rig_from_dict, rig_to_dict

    doc = rig_to_dict(rig)
    sensors = []
    for sd in doc["sensors"]:
        if sd["modality"] != "rgbd":
            sensors.append(sd)
            continue
        colour = {**sd, "name": "rgbd_colour", "modality": "rgb", "frame_id": "rgbd_colour"}
        colour["topics"] = {
            "image": "/rgbd_colour/image",
            "camera_info": "/rgbd_colour/camera_info",
            "ball": "/rgbd_colour/ball",
        }
        depth = {**sd, "modality": "depth"}
        depth["topics"] = {k: v for k, v in sd["topics"].items() if k != "depth"}
        depth["topics"]["image"] = sd["topics"]["depth"]
        sensors += [colour, depth]
    doc["sensors"] = sensors
    doc["name"] = "lab4_rgbd_as_two"
    return rig_from_dict(doc, "lab4_rgbd_as_two")


def calibration_rows(
    seeds: int, frames: int, seed0: int, faults: str = "", depth_scale: str = "fixed"
) -> list[str]:
    from ballcal.capture import FaultSpec, Scene, make_trajectory, simulate
    from ballcal.replay.evaluate import ground_truth_poses, pose_error
    from ballcal.replay.pipeline import RunOptions, run_pipeline

    rig = load_rig(resolve_rig("lab4_rgbd"))
    two = two_sensor_rig(rig)
    errs: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for seed in range(seed0, seed0 + seeds):
        max_rate = max(s.frame_rate_hz for s in rig.sensors)
        traj = make_trajectory(rig, "walk", frames / max_rate, seed=seed)
        scene = Scene.for_rig(rig, seed=seed)
        for label, r in (("rgbd (one sensor)", rig), ("colour + depth (two)", two)):
            with tempfile.TemporaryDirectory() as tmp:
                log = Path(tmp) / "sim.mcap"
                spec = FaultSpec.parse(faults) if faults else None
                simulate(
                    r, log, frames=frames, seed=seed, trajectory=traj, scene=scene, faults=spec
                )
                res = run_pipeline(log, RunOptions(quiet=True, depth_scale=depth_scale))
                truth = ground_truth_poses(log)
            est = res.estimates[res.final_method]
            for name, m in est.items():
                if name == r.reference:
                    continue
                e = pose_error(m, truth[name])
                errs.setdefault((label, name), []).append((e.rot_err_deg, e.trans_err_mm))
            if "rgbd_colour" in est and "rgbd" in est:  # the identity between the two streams
                rel = np.linalg.inv(est["rgbd_colour"]) @ est["rgbd"]
                e = pose_error(rel, np.eye(4))
                key = (label, "rgbd_colour -> rgbd")
                errs.setdefault(key, []).append((e.rot_err_deg, e.trans_err_mm))
    lines = [
        "| declaration | sensor | rot deg med | rot max | t mm med | t max |",
        "|---|---|---|---|---|---|",
    ]
    for (label, name), vals in errs.items():
        a = np.array(vals)
        lines.append(
            f"| {label} | {name} | {np.median(a[:, 0]):.3f} | {a[:, 0].max():.3f} | "
            f"{np.median(a[:, 1]):.1f} | {a[:, 1].max():.1f} |"
        )
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=40, help="frames per class and seed")
    p.add_argument("--seeds", type=int, default=5, help="seeds (default 5)")
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--classes", default=",".join(CLASSES), help="scene classes")
    p.add_argument("--calibration", action="store_true", help="the calibration comparison instead")
    p.add_argument(
        "--cal-frames", type=int, default=200, help="frames per simulated log (calibration)"
    )
    p.add_argument(
        "--faults",
        default="",
        help="simulator faults of both declarations (calibration), e.g. depth_scale.rgbd=1.02",
    )
    p.add_argument(
        "--depth-scale",
        default="fixed",
        choices=["fixed", "estimate"],
        help="the joint solve's depth scale (calibration; default fixed)",
    )
    args = p.parse_args(argv)
    t0 = time.perf_counter()
    if args.calibration:
        print(
            f"calibration, lab4_rgbd, {args.cal_frames} frames, seeds {args.seed}.."
            f"{args.seed + args.seeds - 1}, faults {args.faults or 'none'}, depth scale "
            f"{args.depth_scale}"
        )
        lines = calibration_rows(
            args.seeds, args.cal_frames, args.seed, args.faults, args.depth_scale
        )
    else:
        classes = [c for c in args.classes.split(",") if c]
        bad = [c for c in classes if c not in CLASSES]
        if bad:
            p.error(f"unknown class {', '.join(bad)}; expected {', '.join(CLASSES)}")
        print(
            f"centres, lab4_rgbd sensor rgbd, {args.frames} frames x {args.seeds} seeds per "
            f"class, ranges 1-4 m"
        )
        samples = centre_samples(classes, args.seeds, args.frames, args.seed)
        lines = centre_table(samples, classes, args.seeds)
    print("\n".join(lines))
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
