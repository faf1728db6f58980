"""Simulate a whole capture of a rig into a ballcal MCAP log.

Every sensor renders at its own resolution, intrinsics, distortion and frame
rate while the ball follows a trajectory through the common view. The log
holds, besides the frames:

* each sensor's ``foxglove.CameraCalibration`` on ``sensor.topics.camera_info``;
* ``/ground_truth/tf_static``: the rig's ``ref_from_sensor`` poses (the truth);
* ``/ground_truth/ball``: ``ballcal.BallGroundTruth`` at every capture instant of
  every sensor (``stamp_ns`` = the true capture time, centre in the reference frame,
  ``radius_m`` = the ball's true radius);
* only when a fault changes the physics (``radius_scale``, ``depth_scale``): the
  metadata record ``ballcal.ground_truth`` (``schemas.topics.GROUND_TRUTH_METADATA``) with the
  true ``ball_radius_m``, the ``radius_scale`` and each ``depth_scale.SENSOR``
  (read them with :func:`replay.evaluate.ground_truth_of`).

Frame messages carry the sensor's (possibly faulty) timestamp, which is also
their log time; their publish time is the true capture time, so a scorer can
tell what a fault did. All randomness is seeded: the same arguments give the
same log, byte for byte in the messages.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt

from ballcal.capture.camera import sensor_from_ref_matrix
from ballcal.capture.errors import CaptureError
from ballcal.capture.faults import FaultSpec
from ballcal.capture.lidar import ball_crossing_s, ball_positions, simulate_sweep, sweep_message
from ballcal.capture.props import HOLDERS, Holder
from ballcal.capture.render import render_frame
from ballcal.capture.scene import Scene
from ballcal.capture.tap import FrameTap, LiveMessage
from ballcal.capture.trajectory import Trajectory, make_trajectory, whole_ball_visible
from ballcal.schemas.log import LogWriter
from ballcal.schemas.rig import Modality, Rig

F64 = npt.NDArray[np.float64]
ProgressFn = Callable[[int, int], None]
"""``progress(frames_done, frames_total)``."""

DEFAULT_START_NS = 1_750_000_000_000_000_000
"""Log time of the first capture instant (a fixed epoch keeps logs reproducible)."""

MIN_BALL_RETURNS = 5
"""A LiDAR sweep counts as seeing the ball (``frames_ball_whole``) with this many returns."""


@dataclass
class SensorSimCounts:
    """Per-sensor counters of a simulation."""

    frames_captured: int = 0
    frames_written: int = 0
    frames_dropped: int = 0
    frames_ball_whole: int = 0  # written frames with the whole ball in view (and not hidden)


@dataclass
class SimulationSummary:
    """What :func:`simulate` wrote."""

    path: Path
    rig_name: str
    duration_s: float
    trajectory: str
    sensors: dict[str, SensorSimCounts] = field(default_factory=dict)
    instants_3plus: int = 0
    """Reference-sensor capture instants at which >= 3 sensors see the whole ball."""
    ground_truth_messages: int = 0
    bytes_written: int = 0
    elapsed_s: float = 0.0

    @property
    def frames_written(self) -> int:
        """Frames written over all sensors."""
        return sum(c.frames_written for c in self.sensors.values())

    def describe(self) -> str:
        """A few lines for the terminal."""
        lines = [
            f"{self.path}: rig {self.rig_name}, {self.duration_s:.1f} s of {self.trajectory}, "
            f"{self.frames_written} frames, {self.bytes_written / 1e6:.1f} MB in "
            f"{self.elapsed_s:.1f} s; {self.instants_3plus} instants with >= 3 sensors "
            "seeing the whole ball"
        ]
        for name, c in self.sensors.items():
            lines.append(
                f"  {name:<10} written {c.frames_written:>5}  dropped {c.frames_dropped:>4}  "
                f"whole ball in view {c.frames_ball_whole:>5}"
            )
        return "\n".join(lines)


@dataclass(frozen=True)
class _Event:
    stamp_ns: int
    true_ns: int
    sensor_index: int
    frame_index: int


def capture_times_s(rate_hz: float, duration_s: float) -> F64:
    """Capture instants (s from the start) of a sensor running at ``rate_hz``."""
    n = int(np.floor(duration_s * rate_hz + 1e-9))
    return np.arange(n, dtype=np.float64) / rate_hz


def simulate(
    rig: Rig,
    out_path: str | Path,
    *,
    frames: int = 300,
    seed: int = 0,
    trajectory: str | Trajectory = "walk",
    faults: FaultSpec | None = None,
    progress: ProgressFn | None = None,
    speed_m_s: float = 0.6,
    clutter: str = "moderate",
    distractors: int = 0,
    occluders: int = 0,
    motion_blur: bool = False,
    exposure_ms: float = 8.0,
    lighting: str = "constant",
    noise: bool = True,
    jpeg_quality: int = 90,
    image_format: str = "jpeg",
    start_ns: int = DEFAULT_START_NS,
    scene: Scene | None = None,
    holder: str = "none",
    background: str = "plain",
    tap: FrameTap | None = None,
) -> SimulationSummary:
    """Render ``rig`` capturing a moving ball and write the MCAP log ``out_path``.

    ``frames``: frames of the fastest sensor (the duration is ``frames`` / its
    rate; slower sensors give proportionally fewer). ``trajectory``: ``walk``,
    ``grid``, a waypoint file or a :class:`Trajectory`. ``faults``: see
    :class:`FaultSpec`. ``lighting``: ``constant`` or ``varying`` (slow gain
    changes per sensor). ``image_format``: ``jpeg`` or ``png`` for colour, mono
    and IR (depth is always lossless 16UC1). The rig's ``ref_from_sensor`` poses
    are the ground truth (a sensor without one sits at the reference). ``holder``:
    ``none``, ``stick`` or ``hand`` (:class:`capture.props.Holder`: one direction per
    log, drawn from the seed, pointing down and tilted up to 40 deg towards or away from
    the reference camera); ``background``: ``plain`` or ``textured`` (high-contrast
    panels behind the working volume, :data:`capture.scene.BACKGROUNDS`). Overexposure and
    depth edge bleeding are faults (``exposure``, ``depth_bleed_px``).

    ``tap``: a live monitor (:class:`capture.tap.FrameTap`) offered every camera frame as
    rendered; its messages are written into the log (sorted by log time, after the frames,
    so the log's bytes depend only on what the tap computed); when it asks to stop, the
    capture ends after the frame being rendered (the summary counts what was written).
    """
    from ballcal.schemas import (
        camera_calibration,
        compressed_image,
        raw_image,
        rig_transforms,
        topics,
    )

    t_start = time.perf_counter()
    if frames < 1:
        raise CaptureError(f"simulate: frames {frames}: expected at least 1")
    if lighting not in ("constant", "varying"):
        raise CaptureError(f"simulate: lighting {lighting!r}: expected constant or varying")
    if image_format not in ("jpeg", "png"):
        raise CaptureError(f"simulate: image format {image_format!r}: expected jpeg or png")
    if holder not in HOLDERS:
        raise CaptureError(f"simulate: holder {holder!r}: expected one of {', '.join(HOLDERS)}")
    faults = faults or FaultSpec()
    names = rig.sensor_names
    faults.check(names, depth_sensors=[s.name for s in rig.sensors if s.modality is Modality.DEPTH])
    cams = [s for s in rig.sensors if s.modality.is_camera]
    lidars = [s for s in rig.sensors if s.modality.is_lidar]
    if not cams:
        raise CaptureError(f"rig {rig.name}: no camera sensor to simulate")
    max_rate = max(s.frame_rate_hz * faults.rate_factor(s.name) for s in cams)
    duration_s = frames / max_rate
    scn = scene or Scene.for_rig(
        rig,
        clutter=clutter,
        seed=seed,
        distractors=distractors,
        occluders=occluders,
        backdrop=background,
    )
    floor_y = float(scn.room_hi_m[1])
    traj = (
        trajectory
        if isinstance(trajectory, Trajectory)
        else make_trajectory(
            rig, trajectory, duration_s, seed=seed, speed_m_s=speed_m_s, floor_y_m=floor_y
        )
    )
    # the ball's true radius (radius_scale fault); the rig in the log keeps the nominal one
    radius = faults.true_radius_m(rig.ball.radius_m)
    colour = rig.ball.colour_hint_rgb

    # ------------------------------------------------------------ the capture plan
    rng_plan = np.random.default_rng([seed, 1])
    events: list[_Event] = []
    counts = {s.name: SensorSimCounts() for s in [*cams, *lidars]}
    hidden: dict[str, list[tuple[float, float]]] = {s.name: [] for s in [*cams, *lidars]}
    burst_pool = list(faults.burst_sensors) or [s.name for s in cams if s.name != rig.reference]
    for _ in range(faults.bursts):
        if not burst_pool:
            break
        who = str(rng_plan.choice(burst_pool))
        t0 = float(rng_plan.uniform(0, max(duration_s - faults.burst_s, 0.0)))
        hidden[who].append((t0, t0 + faults.burst_s))
    true_times: set[int] = set()
    lidar_gt: dict[tuple[int, int], int] = {}  # (sensor, sweep) -> true ns the ball is swept
    for si, s in enumerate(rig.sensors):
        rate = s.frame_rate_hz * faults.rate_factor(s.name)
        t_s = capture_times_s(rate, duration_s)
        rng_s = np.random.default_rng([seed, 2, si])
        jitter = rng_s.normal(0.0, faults.jitter_std_ms(s.name) * 1e6, t_s.size)
        dropped = rng_s.random(t_s.size) < faults.drop_prob(s.name)
        offset = faults.clock_offset_ns(s.name)
        for k, t in enumerate(t_s):
            true_ns = start_ns + round(float(t) * 1e9)
            true_times.add(true_ns)
            counts[s.name].frames_captured += 1
            if dropped[k]:
                counts[s.name].frames_dropped += 1
                continue
            stamp = true_ns + offset + round(float(jitter[k]))
            events.append(_Event(max(stamp, 0), true_ns, si, k))
            if s.modality.is_lidar:  # ground truth when the sweep passes the ball
                crossing = ball_crossing_s(s, traj, float(t))
                if crossing is not None:
                    lidar_gt[(si, k)] = true_ns + round(crossing * 1e9)
                    true_times.add(lidar_gt[(si, k)])
    events.sort(key=lambda e: (e.stamp_ns, e.sensor_index))

    # ------------------------------------------------------------ instants >= 3 sensors
    ref = rig.sensor(rig.reference)
    ref_t = capture_times_s(ref.frame_rate_hz * faults.rate_factor(ref.name), duration_s)
    ref_pos = traj.position(ref_t)
    vis = np.stack(
        [
            whole_ball_visible(s, ref_pos, radius) & ~_in_windows(ref_t, hidden[s.name])
            for s in cams
        ],
        axis=1,
    )
    instants_3plus = int((vis.sum(axis=1) >= min(3, len(cams))).sum())

    summary = SimulationSummary(
        path=Path(out_path),
        rig_name=rig.name,
        duration_s=duration_s,
        trajectory=traj.kind,
        sensors=counts,
        instants_3plus=instants_3plus,
    )
    sensor_from_ref = {s.name: sensor_from_ref_matrix(s) for s in [*cams, *lidars]}
    holders: dict[str, Holder | None] = {s.name: None for s in cams}
    if holder != "none":
        # the reference optical axis, in the reference frame
        axis_ref = np.asarray(np.linalg.inv(sensor_from_ref[ref.name])[:3, 2], dtype=np.float64)
        held = Holder.random(holder, np.random.default_rng([seed, 13]), towards_camera=-axis_ref)
        holders = {s.name: held.rotated(sensor_from_ref[s.name][:3, :3]) for s in cams}
    phase = {s.name: float(rng_plan.uniform(0, 2 * np.pi)) for s in cams}
    total = len(events)
    with LogWriter(
        out_path,
        rig,
        kind="capture",
        extra={
            "source": "sim",
            "seed": str(seed),
            "trajectory": traj.kind,
            "frames": str(frames),
            # the scene, so a log's ground truth can be rebuilt (e.g. what occludes the
            # ball): Scene.for_rig(rig, clutter=, seed=, distractors=, occluders=)
            **(
                {
                    "clutter": clutter,
                    "distractors": str(distractors),
                    "occluders": str(occluders),
                }
                if scene is None
                else {"scene": "custom"}
            ),
            **({"holder": holder} if holder != "none" else {}),
            **({"background": background} if background != "plain" and scene is None else {}),
        },
        atomic=True,
    ) as writer:
        if faults.changes_truth:
            writer.add_metadata(
                topics.GROUND_TRUTH_METADATA, faults.ground_truth_metadata(rig.ball.radius_m)
            )
        for s in cams:
            writer.write(s.topics.camera_info, camera_calibration(s, start_ns), start_ns)
        # LiDAR sweeps: foxglove.PointCloud (3D) / foxglove.LaserScan (2D) on the data topic,
        # stamped at the sweep's start; ground truth also when each sweep passes the ball
        writer.write(topics.GROUND_TRUTH_TF, rig_transforms(rig, start_ns), start_ns)
        ref_frame = ref.frame_id
        gt_times = sorted(true_times)
        gt_pos = traj.position((np.array(gt_times) - start_ns) / 1e9)
        gt_iter = 0
        ev_pos = traj.position(np.array([(e.true_ns - start_ns) / 1e9 for e in events]))
        live: list[LiveMessage] = []
        stopped_at_ns: int | None = None
        for n_done, ev in enumerate(events, 1):
            if tap is not None and tap.stop_requested:
                stopped_at_ns = events[n_done - 2].stamp_ns if n_done > 1 else 0
                break
            # ground truth up to this frame's log time, in time order
            while gt_iter < len(gt_times) and gt_times[gt_iter] <= ev.stamp_ns:
                _write_gt(writer, gt_times[gt_iter], gt_pos[gt_iter], radius, ref_frame)
                gt_iter += 1
            s = rig.sensors[ev.sensor_index]
            t_true = (ev.true_ns - start_ns) / 1e9
            if s.modality.is_lidar:
                sweep = simulate_sweep(
                    s,
                    scn,
                    ball_positions(s, traj, t_true),
                    radius,
                    np.random.default_rng([seed, 4, ev.sensor_index, ev.frame_index]),
                    noise=noise,
                )
                writer.write(
                    s.topics.image,
                    sweep_message(s, sweep, ev.stamp_ns),
                    ev.stamp_ns,
                    publish_time_ns=ev.true_ns,
                )
                c = counts[s.name]
                c.frames_written += 1
                c.frames_ball_whole += int(sweep.ball_points >= MIN_BALL_RETURNS)
                if progress is not None:
                    progress(n_done, total)
                continue
            m = sensor_from_ref[s.name]
            centre_ref = ev_pos[n_done - 1]
            centre = m[:3, :3] @ centre_ref + m[:3, 3]
            blur = None
            if motion_blur:
                ts = t_true + np.linspace(-0.5, 0.5, 5) * exposure_ms * 1e-3
                blur = traj.position(ts) @ m[:3, :3].T + m[:3, 3]
            visible = not _in_windows(np.array([t_true]), hidden[s.name])[0]
            gain = (
                1.0 + 0.2 * np.sin(2 * np.pi * t_true / 6.0 + phase[s.name])
                if lighting == "varying"
                else 1.0
            ) * faults.exposure_factor(s.name)
            rng = np.random.default_rng([seed, 4, ev.sensor_index, ev.frame_index])
            img = render_frame(
                s,
                centre,
                radius,
                rng=rng,
                scene=scn,
                colour_rgb=colour,
                noise=noise,
                visible=visible,
                blur_path_sensor_m=blur,
                gain=float(gain),
                depth_scale=faults.depth_scale_factor(s.name),
                holder=holders[s.name],
                depth_bleed_px=faults.bleed_px(s.name),
            )
            if s.modality is Modality.DEPTH:
                msg = raw_image(img, s.frame_id, ev.stamp_ns)
            else:
                msg = compressed_image(
                    img, s.frame_id, ev.stamp_ns, fmt=image_format, quality=jpeg_quality
                )
            writer.write(s.topics.image, msg, ev.stamp_ns, publish_time_ns=ev.true_ns)
            if tap is not None:
                tap.offer(s.name, ev.frame_index, ev.stamp_ns, img)
                live += tap.poll()
            c = counts[s.name]
            c.frames_written += 1
            if visible and bool(whole_ball_visible(s, centre_ref[None], radius)[0]):
                c.frames_ball_whole += 1
            if progress is not None:
                progress(n_done, total)
        last_ns = gt_times[-1] if gt_times else 0
        if tap is not None:
            live += tap.finish()
            if stopped_at_ns is not None:  # ended early: ground truth up to the last frame
                last_ns = stopped_at_ns
            for topic, live_msg, live_ns in sorted(live, key=lambda m: m[2]):
                writer.write(topic, live_msg, live_ns)
        while gt_iter < len(gt_times) and gt_times[gt_iter] <= last_ns:
            _write_gt(writer, gt_times[gt_iter], gt_pos[gt_iter], radius, ref_frame)
            gt_iter += 1
        summary.ground_truth_messages = gt_iter
    summary.bytes_written = Path(out_path).stat().st_size
    summary.elapsed_s = time.perf_counter() - t_start
    return summary


def _write_gt(writer: LogWriter, stamp_ns: int, centre_ref: F64, radius: float, frame: str) -> None:
    from ballcal.schemas import topics
    from ballcal.schemas.gen import ballcal_pb2

    msg = ballcal_pb2.BallGroundTruth()
    msg.stamp_ns = stamp_ns
    msg.centre_ref_m.extend(float(v) for v in centre_ref)
    msg.radius_m = radius
    msg.frame_id = frame
    writer.write(topics.GROUND_TRUTH_BALL, msg, stamp_ns)


def _in_windows(t_s: F64, windows: list[tuple[float, float]]) -> npt.NDArray[np.bool_]:
    out = np.zeros(t_s.shape, dtype=bool)
    for a, b in windows:
        out |= (t_s >= a) & (t_s < b)
    return out
