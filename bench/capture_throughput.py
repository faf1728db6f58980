"""Capture writer path: can it record 4 x 1280x720 colour + 1 x 640x480 depth at 30 fps?

Frames are pre-rendered by the simulator and fed from memory, so only the
capture path is measured: reader threads (JPEG / 16UC1 encoding), bounded
queues, the single MCAP writer. Three measurements in one run:

* real time: live sources paced at 30 fps for ``--seconds``; a frame that finds
  its queue full is dropped (and counted). CPU seconds per recorded second
  (process CPU time, all threads) and MB/s; "keeps up" = nothing dropped.
* flat out: the same frames unpaced, as fast as the path goes (x real time).
* baseline: one thread encoding and writing each frame in turn (no reader
  threads), the ratio column compares the threaded path with it.
* real time + live: the real-time run with ``--live`` (``replay.livetap.LiveTap``, as
  ``ballcal capture --live``: the decimated frames detected in a worker process, the
  quick calibration, the live messages into the log), side by side with the run without:
  frames dropped from the recording must stay 0; the live columns count the decimated
  frames the worker detected and those it skipped (it was behind). CPU includes the
  worker process.

    .venv/bin/python bench/capture_throughput.py [--seconds 6] [--compression zstd]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from ballcal.capture import ArraySource, Scene, record, render_frame
from ballcal.schemas import LogWriter, Rig, compressed_image, load_rig, raw_image
from ballcal.schemas.rig import BallSpec

RIGS = Path(__file__).resolve().parent.parent / "rigs"
RATE = 30.0


class LiveArray(ArraySource):
    """A memory source that behaves like a camera: never waits for the writer."""

    live = True


def bench_rig() -> Rig:
    car = load_rig(RIGS / "atlascar2.yaml")
    lab = load_rig(RIGS / "lab4.yaml")
    colour = car.sensor("s0")
    sensors = [
        dataclasses.replace(
            colour,
            name=f"c{i}",
            frame_id=f"c{i}",
            frame_rate_hz=RATE,
            topics=dataclasses.replace(
                colour.topics,
                image=f"/c{i}/image",
                camera_info=f"/c{i}/camera_info",
                ball=f"/c{i}/ball",
            ),
        )
        for i in range(4)
    ]
    sensors.append(
        dataclasses.replace(lab.sensor("depth"), name="d0", frame_id="d0", frame_rate_hz=RATE)
    )
    return Rig(name="bench5", reference="c0", ball=BallSpec(radius_m=0.3), sensors=tuple(sensors))


def prerender(rig: Rig, n: int = 6) -> dict[str, list[Any]]:
    scene = Scene.default("moderate")
    out: dict[str, list[Any]] = {}
    for k, s in enumerate(rig.sensors):
        rng = np.random.default_rng(k)
        out[s.name] = [
            render_frame(s, np.array([0.1 * i - 0.3, 0.0, 3.0]), 0.3, rng=rng, scene=scene)
            for i in range(n)
        ]
    return out


def _children_cpu_s() -> float:
    t = os.times()
    return t.children_user + t.children_system


def run_record(
    rig: Rig,
    frames: dict[str, list[Any]],
    n: int,
    path: Path,
    *,
    live: bool,
    compression: str,
    monitor: bool = False,
) -> dict[str, float]:
    cls = LiveArray if live else ArraySource
    sources = {s.name: cls(s, frames[s.name], frames=n, realtime=live) for s in rig.sensors}
    tap = None
    if monitor:
        from ballcal.detect import default_model_path
        from ballcal.replay.livetap import LiveTap

        tap = LiveTap(rig, blocking=False, model_path=default_model_path()).start()
    c0, t0, k0 = time.process_time(), time.perf_counter(), _children_cpu_s()
    res = record(
        rig,
        path,
        sources,
        handle_signals=False,
        compression=compression,
        queue_frames=8,
        tap=tap,
    )
    if tap is not None:
        tap.close()
    wall = time.perf_counter() - t0
    cpu = time.process_time() - c0 + _children_cpu_s() - k0
    written = sum(s.written for s in res.sensors.values())
    dropped = sum(s.dropped for s in res.sensors.values())
    return {
        "wall": wall,
        "cpu": cpu,
        "written": written,
        "dropped": dropped,
        "bytes": float(path.stat().st_size),
        "sets": n,
        "live_detected": float(tap.processed) if tap is not None else float("nan"),
        "live_skipped": float(tap.skipped) if tap is not None else float("nan"),
        "live_ready": float(tap.ready_at_frame) if tap and tap.ready_at_frame else float("nan"),
    }


def run_baseline(
    rig: Rig, frames: dict[str, list[Any]], n: int, path: Path, compression: str
) -> dict[str, float]:
    c0, t0 = time.process_time(), time.perf_counter()
    written = 0
    with LogWriter(path, rig, kind="capture", compression=compression) as w:
        for i in range(n):
            stamp = round(i * 1e9 / RATE)
            for s in rig.sensors:
                img = frames[s.name][i % len(frames[s.name])]
                msg = (
                    raw_image(img, s.frame_id, stamp)
                    if img.dtype == np.uint16
                    else compressed_image(img, s.frame_id, stamp)
                )
                w.write(s.topics.image, msg, stamp)
                written += 1
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "wall": wall,
        "cpu": cpu,
        "written": written,
        "dropped": 0,
        "bytes": float(path.stat().st_size),
        "sets": n,
        "live_detected": float("nan"),
        "live_skipped": float("nan"),
        "live_ready": float("nan"),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=6.0, help="real-time run length")
    ap.add_argument("--compression", default="zstd", choices=["zstd", "lz4", "none"])
    args = ap.parse_args()
    rig = bench_rig()
    frames = prerender(rig)
    n_rt = int(args.seconds * RATE)
    n_flat = 120
    print(
        f"capture path: 4 x 1280x720 colour (JPEG q90) + 1 x 640x480 depth (16UC1) at "
        f"{RATE:g} fps, MCAP {args.compression} chunks, {os.cpu_count()} CPUs"
    )
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        rt = run_record(rig, frames, n_rt, d / "rt.mcap", live=True, compression=args.compression)
        rt_live = run_record(
            rig, frames, n_rt, d / "rtl.mcap", live=True, compression=args.compression, monitor=True
        )
        flat = run_record(
            rig, frames, n_flat, d / "flat.mcap", live=False, compression=args.compression
        )
        base = run_baseline(rig, frames, n_flat, d / "base.mcap", args.compression)
    print(
        f"{'run':<28} {'frames':>7} {'wall s':>7} {'CPU s':>7} {'CPU s/rec s':>12} "
        f"{'MB/s rec':>9} {'dropped':>8} {'x real time':>12} {'vs baseline':>12} "
        f"{'live det':>9} {'live skip':>10}"
    )
    for name, r in (
        ("real time (live, paced)", rt),
        ("real time + --live", rt_live),
        ("flat out (threaded)", flat),
        ("baseline (one thread)", base),
    ):
        rec_s = r["sets"] / RATE
        speed = rec_s / r["wall"]
        ratio = base["wall"] / r["wall"] if name.startswith(("flat", "base")) else float("nan")
        det, skip = r["live_detected"], r["live_skipped"]
        live_cols = f"{int(det):>9} {int(skip):>10}" if det == det else f"{'-':>9} {'-':>10}"
        print(
            f"{name:<28} {int(r['written']):>7} {r['wall']:>7.2f} {r['cpu']:>7.2f} "
            f"{r['cpu'] / rec_s:>12.2f} {r['bytes'] / 1e6 / rec_s:>9.1f} {int(r['dropped']):>8} "
            f"{speed:>11.2f}x {ratio:>11.2f}x {live_cols}"
        )
    keeps = rt["dropped"] == 0 and rt["written"] == 5 * n_rt
    print(
        f"\nkeeps up in real time: {'yes' if keeps else 'NO'} "
        f"({int(rt['dropped'])} of {5 * n_rt} frames dropped); CPU use while recording: "
        f"{rt['cpu'] / (n_rt / RATE):.2f} cores (target < 1)"
    )
    keeps_live = rt_live["dropped"] == 0 and rt_live["written"] == 5 * n_rt
    print(
        f"with --live: {'yes' if keeps_live else 'NO'} ({int(rt_live['dropped'])} of "
        f"{5 * n_rt} frames dropped); the live worker detected {int(rt_live['live_detected'])} "
        f"decimated frames and skipped {int(rt_live['live_skipped'])}; CPU "
        f"{rt_live['cpu'] / (n_rt / RATE):.2f} cores (recorder + worker)"
    )


if __name__ == "__main__":
    main()
