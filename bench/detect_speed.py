"""Detection speed per sensor type: frames/s and the ratio to the decode floor.

Frames come from the simulator (moderate clutter, the ball on a smooth loop on each
sensor's own optical axis, ``--distance-m`` in front of it on average, or at the distance
where it is ``--radius-px`` large), encoded as the capture stage logs them (JPEG for the
rgb/mono/ir images and an rgbd camera's colour, 16UC1 raw for depth). The sensors: lab4's
four cameras and the ``rgbd`` camera of lab4_rgbd (colour + registered depth, one sensor).
Every row is measured in the same run, single-threaded (cv2.setNumThreads(1)), so the
ratios hold on a shared machine even when absolute numbers drift.

Rows: ``decode`` (the floor: decoding the same frames — JPEG, or the raw depth image's
copy; an rgbd frame both), ``hough coarse`` (decode + coarse candidates on the whole
frame; rgbd: on its colour image), ``onnx coarse`` (decode + ballnet, when
``detect/models/ballnet.onnx`` exists), ``full, no tracking`` (every frame searched from
scratch), ``full hough`` and ``full auto`` (decode + coarse + refine + 3D with tracking, as
``ballcal detect`` runs; rgbd: ``detect_rgbd_frame``, the colour part, the depth sphere on
the colour disc and the fusion). Per sensor also the loop's mean distance (m), the ball's
image radius (px, truth) and, for ``full auto``, the frames detected and the median /
largest 3D centre error (mm) against the simulator's truth.

Usage: ``.venv/bin/python bench/detect_speed.py [--frames 60] [--repeat 3] [--clock
cpu|wall|both] [--distance-m 2.6 | --radius-px 100]`` (``--clock cpu``: this process's CPU
time, for a machine other jobs share; ``both``: a CPU-time and a wall-time table, each
row's rates from the same runs).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ballcal import capture
from ballcal.detect import (
    RgbdTrack,
    TrackState,
    default_model_path,
    detect_frame,
    detect_rgbd_frame,
    load_model,
)
from ballcal.detect.coarse import coarse_candidates, intensity_u8
from ballcal.schemas import compressed_image, decode_image, load_rig, raw_image
from ballcal.schemas.rig import Modality, rgbd_streams

REPO = Path(__file__).resolve().parent.parent


LOOP_M = np.array([0.5, 0.25, 2.6])
"""The loop's amplitudes (x, y) and mean depth (z) at the default distance, metres."""


def loop_depths(n: int) -> npt.NDArray[np.float64]:
    """(n,) the loop's depth at each frame as a fraction of its mean."""
    t = np.arange(n) / 30.0
    return np.asarray(1.0 + 0.6 / 2.6 * np.sin(0.5 * t), dtype=np.float64)


def loop_distance_m(sensor: Any, radius_m: float, radius_px: float, n: int) -> float:
    """The loop's mean distance at which the ball's largest image radius over ``n`` frames
    is about ``radius_px`` (f R / z at the loop's nearest depth), kept inside the sensor's
    working range (its nearest depth at the near end or beyond: lab4's IR camera, f = 300
    px, sees at most 45 px balls inside its range)."""
    f = float(sensor.camera_matrix[0, 0])
    near = max(f * radius_m / radius_px, float(sensor.working_range_m[0]))
    return near / float(loop_depths(n).min())


def make_frames(
    rig: Any, name: str, n: int, seed: int, distance_m: float = 2.6
) -> tuple[list[Any], npt.NDArray[np.float64]]:
    """``n`` encoded frames of sensor ``name`` and the ball's (n, 3) true centres (sensor
    frame, m): the ball moving on a smooth loop on the sensor's own optical axis,
    ``distance_m`` in front of it on average (the loop scaled with the distance, so that the
    ball stays in view and its image size varies by up to +-23 %: 2.6 m gives lab4's 20-30 px
    balls). An rgbd sensor's frame is a (colour, depth) pair of messages."""
    s = rig.sensor(name)
    rng = np.random.default_rng(seed)
    out: list[Any] = []
    k = distance_m / 2.6
    zs = loop_depths(n)
    centres = np.zeros((n, 3))
    views = rgbd_streams(s) if s.modality is Modality.RGBD else (s,)
    for i in range(n):
        t = i / 30.0
        c = k * LOOP_M * np.array([np.sin(0.9 * t), np.cos(1.3 * t), zs[i]])
        centres[i] = c
        msgs = []
        for v in views:
            img = capture.render_frame(v, c, rig.ball.radius_m, rng=rng, clutter="moderate")
            msgs.append(
                raw_image(img, v.frame_id, i)
                if v.modality is Modality.DEPTH
                else compressed_image(img, v.frame_id, i)
            )
        out.append(tuple(msgs) if len(msgs) > 1 else msgs[0])
    return out, centres


CLOCKS: dict[str, Callable[[], float]] = {"wall": time.perf_counter, "cpu": time.process_time}
"""``--clock``: wall-clock time, or this process's CPU time (what the frames cost whatever
else runs on the machine; detection is single-threaded here)."""


def rate(
    fn: Callable[[], int], repeat: int, clock: Callable[[], float] = time.perf_counter
) -> float:
    """Best frames/s over ``repeat`` runs of ``fn`` (which returns frames processed)."""
    return rates(fn, repeat, {"clock": clock})["clock"]


def rates(
    fn: Callable[[], int], repeat: int, clocks: dict[str, Callable[[], float]]
) -> dict[str, float]:
    """Best frames/s per clock over ``repeat`` runs of ``fn`` (which returns frames
    processed), every clock read round the same runs."""
    best = dict.fromkeys(clocks, 0.0)
    for _ in range(repeat):
        t0 = {k: c() for k, c in clocks.items()}
        n = fn()
        for k, c in clocks.items():
            best[k] = max(best[k], n / max(c() - t0[k], 1e-9))
    return best


def image_radius_px(sensor: Any, centres_m: npt.NDArray[np.float64], radius_m: float) -> Any:
    """(n,) the ball's image radius (px) at each centre: f R / sqrt(d² − R²)."""
    f = float(sensor.camera_matrix[0, 0])
    d = np.linalg.norm(centres_m, axis=1)
    return f * radius_m / np.sqrt(d * d - radius_m * radius_m)


def main(argv: list[str] | None = None) -> int:
    import cv2

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=60, help="frames per sensor (default 60)")
    p.add_argument("--repeat", type=int, default=3, help="runs per row, the best kept (default 3)")
    p.add_argument(
        "--clock",
        choices=[*sorted(CLOCKS), "both"],
        default="wall",
        help="wall-clock time or this process's CPU time (default wall; cpu on a shared "
        "machine; both: a table for each, from the same runs)",
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--distance-m",
        type=float,
        default=2.6,
        help="mean ball distance in front of each sensor (m; default 2.6: 20-30 px balls on "
        "lab4's 640x480 cameras)",
    )
    where.add_argument(
        "--radius-px",
        type=float,
        default=None,
        help="instead: per sensor the distance at which the nearest ball is this large (px), "
        "within the sensor's working range (e.g. 100: the large-ball case)",
    )
    args = p.parse_args(argv)
    clocks = {k: CLOCKS[k] for k in (("cpu", "wall") if args.clock == "both" else (args.clock,))}
    cv2.setNumThreads(1)
    rig = load_rig(REPO / "rigs" / "lab4.yaml")
    rgbd_rig = load_rig(REPO / "rigs" / "lab4_rgbd.yaml")
    radius = rig.ball.radius_m
    hint = rig.ball.colour_hint_rgb
    model_path = default_model_path()
    model = load_model(model_path) if model_path is not None else None
    rows: dict[str, dict[str, dict[str, float]]] = {k: {} for k in clocks}
    extra: dict[str, str] = {}
    sensors = [(rig, s) for s in rig.sensors] + [
        (rgbd_rig, s) for s in rgbd_rig.sensors if s.modality is Modality.RGBD
    ]
    for srig, s in sensors:
        dist = (
            args.distance_m
            if args.radius_px is None
            else loop_distance_m(s, radius, args.radius_px, args.frames)
        )
        frames, truth = make_frames(srig, s.name, args.frames, seed=1, distance_m=dist)
        is_rgbd = s.modality is Modality.RGBD
        colour_view = rgbd_streams(s)[0] if is_rgbd else s
        h = hint if colour_view.modality is Modality.RGB else None

        def images(m: Any) -> Any:
            return tuple(decode_image(x) for x in m) if isinstance(m, tuple) else decode_image(m)

        def decode(frames: list[Any] = frames) -> int:
            for m in frames:
                images(m)
            return len(frames)

        def hough(frames: list[Any] = frames, s: Any = colour_view, h: Any = h) -> int:
            for m in frames:
                img = images(m)
                img = img[0] if isinstance(img, tuple) else img
                coarse_candidates(s, intensity_u8(s, img, h), radius)
            return len(frames)

        def onnx(frames: list[Any] = frames, s: Any = colour_view) -> int:
            assert model is not None
            for m in frames:
                img = images(m)
                img = img[0] if isinstance(img, tuple) else img
                model.detect(intensity_u8(s, img, None), img)
            return len(frames)

        found: list[Any] = []

        def full(
            frames: list[Any] = frames,
            s: Any = s,
            h: Any = h,
            det: str = "hough",
            track: bool = True,
            found: list[Any] = found,
        ) -> int:
            state: Any = None
            found.clear()
            for i, m in enumerate(frames):
                if i % 32 == 0 or not track:
                    state = RgbdTrack() if s.modality is Modality.RGBD else TrackState()
                img = images(m)
                if isinstance(img, tuple):
                    obs = detect_rgbd_frame(
                        s,
                        img[0],
                        img[1],
                        radius,
                        detector=det,
                        state=state,
                        model=model,
                        hint_rgb=h,
                        seed=i,
                    ).observation
                else:
                    obs = detect_frame(
                        s, img, radius, detector=det, state=state, model=model, hint_rgb=h, seed=i
                    )
                found.append(obs.centre_m if obs.detected else None)
            return len(frames)

        runs: dict[str, Callable[[], int]] = {"decode": decode, "hough coarse": hough}
        if model is not None:
            runs["onnx coarse"] = onnx
        runs["full, no tracking"] = lambda: full(track=False)
        runs["full hough"] = full
        if model is not None:
            runs["full auto (onnx)"] = lambda: full(det="auto")
        for name, fn in runs.items():
            for k, v in rates(fn, args.repeat, clocks).items():
                rows[k].setdefault(f"{s.name} {s.width_px}x{s.height_px}", {})[name] = v
        rpx = image_radius_px(colour_view, truth, radius)
        err = [
            1e3 * float(np.linalg.norm(c - t))
            for c, t in zip(found, truth, strict=True)
            if c is not None
        ]
        label = f"{s.name} {s.width_px}x{s.height_px}"
        extra[label] = (
            f"{dist:6.2f} {rpx.min():4.0f}-{rpx.max():<4.0f} {len(err):>3}/{len(found):<3} "
            + (f"{np.median(err):6.2f} {max(err):6.2f}" if err else f"{'-':>6} {'-':>6}")
        )
    where_text = (
        f"ball {args.distance_m:g} m in front of each sensor on average"
        if args.radius_px is None
        else f"nearest ball {args.radius_px:g} px (within the working range)"
    )
    for clock_name, table in rows.items():
        names = list(next(iter(table.values())).keys())
        print(
            f"detection speed, frames/s (x = ratio to decode-only), {args.frames} frames, "
            f"1 thread, {clock_name} clock, {where_text}"
        )
        print(
            f"{'sensor':<16}"
            + "".join(f"{n:>22}" for n in names)
            + f"  {'dist m':>6} {'r px':>9} {'found':>7} {'err mm':>6} {'max':>6}"
        )
        for sensor, r in table.items():
            cells = []
            for n in names:
                v = r.get(n)
                cells.append(f"{v:>12.0f} ({r['decode'] / v:4.1f}x)" if v else f"{'-':>22}")
            print(f"{sensor:<16}" + "".join(f"{c:>22}" for c in cells) + "  " + extra[sensor])
    if model is None:
        print("(no detect/models/ballnet.onnx: ONNX rows skipped)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
