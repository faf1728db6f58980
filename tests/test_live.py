"""Live feedback (``replay.live``, ``replay.livetap``, ``simulate/capture --live``).

The readiness verdict is checked against the offline calibration of the same log: the
pipeline's detection of every frame (``detect_log``) and its calibration stage
(``calibrate_with_rig`` with ``ballcal run``'s defaults) on the log cut at each frame.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ballcal.capture import Trajectory, project_points, sensor_from_ref_matrix, simulate
from ballcal.capture.trajectory import walk
from ballcal.detect import Circle, Observation
from ballcal.replay.live import (
    LIVE_STATUS_TOPIC,
    Decimator,
    LiveMonitor,
    LiveOptions,
    coverage_topic,
)
from ballcal.replay.livetap import LiveTap
from ballcal.schemas import Rig, open_log

FRAMES = 150
CENTRAL_S = 1.5
TARGET_MM, TARGET_DEG = 4.0, 0.08


def central_then_walk(rig: Rig, duration_s: float, seed: int) -> Trajectory:
    """The ball held near the middle of the common view (±2 cm) for ``CENTRAL_S``, then a
    walk through the volume: the calibration is poorly conditioned, then fast improving."""
    w = walk(rig, duration_s, seed=seed)
    rng = np.random.default_rng([seed, 99])
    start = w.points_ref_m[0]
    t_c = np.arange(0.0, CENTRAL_S, 0.25)
    wiggle = start + rng.uniform(-0.02, 0.02, (t_c.size, 3))
    wiggle[0] = start
    times = np.concatenate([t_c, w.times_s[1:] + CENTRAL_S])
    pts = np.concatenate([wiggle, w.points_ref_m[1:]])
    return Trajectory("central-walk", times, pts, smooth=True)


def offline_meets(
    tracks: dict[str, Any],
    rig: Rig,
    frame: int,
    start_ns: int,
    period_ns: int,
    slack: float = 1.0,
) -> bool:
    """Does the offline calibration of the log up to ``frame`` meet the target (× ``slack``)?"""
    from ballcal.calibrate import CalibrationError, CentreTrack
    from ballcal.replay.calibio import calibrate_with_rig
    from ballcal.replay.pipeline import RunOptions

    cut = start_ns + frame * period_ns + period_ns // 2
    sub = {}
    for name, t in tracks.items():
        keep = t.stamps_ns <= cut
        if keep.sum() == 0:
            continue
        sub[name] = CentreTrack(
            name, t.stamps_ns[keep], t.centres_m[keep], t.covariances_m2[keep], t.frame_index[keep]
        )
    if rig.reference not in sub:
        return False
    try:
        calib = calibrate_with_rig(sub, rig, rig.reference, RunOptions().calibrate_params())
    except CalibrationError:
        return False
    others = [s.name for s in rig.sensors if s.name != rig.reference]
    joint = calib.joint
    if joint is None or any(n not in joint.sensors for n in others):
        return False
    return all(
        max(joint.sensors[n].t_sigma_mm) <= slack * TARGET_MM
        and max(joint.sensors[n].rpy_sigma_deg) <= slack * TARGET_DEG
        for n in others
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_ready_verdict_matches_offline_calibration(lab_rig: Rig, tmp_path: Path, seed: int) -> None:
    from ballcal.detect import default_model_path, detect_log
    from ballcal.replay.centres import load_centres

    log = tmp_path / "live.mcap"
    traj = central_then_walk(lab_rig, FRAMES / 30.0, seed)
    tap = LiveTap(
        lab_rig,
        LiveOptions(target_mm=TARGET_MM, target_deg=TARGET_DEG),
        blocking=True,
        model_path=default_model_path(),
    ).start()
    simulate(lab_rig, log, frames=FRAMES, seed=seed, trajectory=traj, tap=tap)
    assert tap.error is None
    assert tap.skipped == 0  # blocking: every decimated frame was processed
    ready = tap.ready_at_frame
    assert ready is not None, f"seed {seed}: never ready: {tap.last.line if tap.last else ''}"

    # the offline pipeline recomputes every frame (never the live detector's outputs)
    centres = tmp_path / "live.centres.mcap"
    summary = detect_log(log, centres)
    images = sum(
        info.message_count
        for topic, info in open_log(log).topics().items()
        if topic in {s.topics.image for s in lab_rig.sensors}
    )
    assert sum(s.frames for s in summary.sensors.values()) == images
    tracks = load_centres(centres)
    start_ns = min(int(t.stamps_ns[0]) for t in tracks.values())
    period = round(1e9 / 30)

    # the live solve sees every second frame, and its 1σ from those residuals may be up to
    # a quarter below the offline one's over all frames at the same instant
    assert offline_meets(tracks, lab_rig, ready, start_ns, period, slack=1.25), (
        f"seed {seed}: live ready at frame {ready} before the offline calibration meets the target"
    )
    first = next(
        k for k in range(10, FRAMES) if offline_meets(tracks, lab_rig, k, start_ns, period)
    )
    print(f"seed {seed}: live ready at frame {ready}, offline first meets the target at {first}")
    assert 0.9 * first <= ready <= 1.1 * first, (
        f"seed {seed}: live ready at {ready}, offline at {first}"
    )
    assert first > CENTRAL_S * 30  # the central phase alone never meets the target


def test_live_messages_in_the_log(lab_rig: Rig, tmp_path: Path) -> None:
    """The live status and coverage maps go into the log, one per update, in time order;
    the last status is the tap's last update."""
    from ballcal.replay.cli import main

    log, rrd = tmp_path / "s.mcap", tmp_path / "live.rrd"
    argv = ["simulate", "lab4", "-o", str(log), "--frames", "24", "--live", "--rrd", str(rrd)]
    rc = main([*argv, "-q"])
    assert rc == 0
    reader = open_log(log)
    statuses = [json.loads(m.message.message) for m in reader.messages(topics=[LIVE_STATUS_TOPIC])]
    assert statuses and statuses[-1]["frame"] == 22  # the last frame the decimation kept (2)
    frames = [s["frame"] for s in statuses]
    assert frames == sorted(frames)
    cams = [s for s in lab_rig.sensors if s.modality.is_camera]
    topics = reader.topics()
    for s in cams:
        assert topics[coverage_topic(s)].message_count == len(statuses)
    from rerun.chunk import RrdReader

    paths = set(RrdReader(rrd).store().schema().entity_paths())
    for s in cams:
        assert {f"/live/{s.name}/image", f"/live/{s.name}/coverage"} <= paths
    assert {"/live/covisibility", "/live/readiness", "/live/log"} <= paths


def test_live_flags_need_live(tmp_path: Path, capsys: Any) -> None:
    from ballcal.replay.cli import main

    rc = main(["simulate", "lab4", "-o", str(tmp_path / "s.mcap"), "--rrd", "x.rrd"])
    assert rc != 0
    assert "add --live" in capsys.readouterr().err
    assert not (tmp_path / "s.mcap").exists()


def test_non_tty_status_is_line_per_update(tmp_path: Path, capsys: Any) -> None:
    from ballcal.replay.cli import main

    log = tmp_path / "s.mcap"
    rc = main(["simulate", "lab4", "-o", str(log), "--frames", "24", "--live"])
    assert rc == 0
    err = capsys.readouterr().err
    assert "\r" not in err
    lines = [ln for ln in err.splitlines() if ln.startswith("live frame ")]
    n_status = open_log(log).topics()[LIVE_STATUS_TOPIC].message_count
    assert len(lines) == n_status >= 2
    assert any(ln.startswith("live: ") for ln in err.splitlines())


# ----------------------------------------------------------------------- the pure core


def _observation(rig: Rig, name: str, centre_ref: np.ndarray) -> Observation:
    """An exact detection of a ball at ``centre_ref`` (reference frame) by camera ``name``."""
    s = rig.sensor(name)
    m = sensor_from_ref_matrix(s)
    c = m[:3, :3] @ centre_ref + m[:3, 3]
    uv = project_points(s, c[None])[0]
    r_px = float(s.camera_matrix[0, 0]) * rig.ball.radius_m / float(c[2])
    return Observation(
        name,
        True,
        circle=Circle(cx=float(uv[0]), cy=float(uv[1]), r=r_px, score=1.0, source="test"),
        centre_m=c,
        covariance_m2=np.diag([1e-6, 1e-6, 4e-6]),
    )


def test_coverage_reasons_name_the_missing_thirds(lab_rig: Rig) -> None:
    """A ball kept on the reference camera's optical axis: every camera's coverage is one
    spot; the reasons name the thirds never visited, from the detections' pixels."""
    mon = LiveMonitor(lab_rig, LiveOptions(solve_every=1000))
    period = round(1e9 / 30)
    rng = np.random.default_rng(0)
    for k in range(30):
        p = np.array([0.0, 0.0, 2.0]) + rng.normal(0, 0.01, 3)
        for s in ("rgb", "mono"):
            mon.add_observation(s, k, 1_000_000_000 + k * period, _observation(lab_rig, s, p))
    st = mon.status()
    rgb = st.sensors["rgb"]
    assert not rgb.ready
    assert rgb.thirds[0] == (0, 30, 0)
    assert any("never in the left third or the right third" in r for r in rgb.reasons)
    assert rgb.hints and "left third" in rgb.hints[0]
    assert st.sensors["ir"].reasons == ("ir: ball not seen yet",)
    assert not st.all_ready


def test_pairs_count_shared_detections_and_spread(lab_rig: Rig) -> None:
    mon = LiveMonitor(lab_rig, LiveOptions(solve_every=1000))
    period = round(1e9 / 30)
    pts = np.random.default_rng(1).uniform([-0.4, -0.3, 1.5], [0.4, 0.3, 3.0], (40, 3))
    for k, p in enumerate(pts):
        mon.add_observation("rgb", k, k * period, _observation(lab_rig, "rgb", p))
        if k % 2 == 0:  # mono sees every other instant, 3 ms late (inside the tolerance)
            mon.add_observation("mono", k, k * period + 3_000_000, _observation(lab_rig, "mono", p))
    link = next(p for p in mon.pairs() if {p.a, p.b} == {"rgb", "mono"})
    assert link.shared == 20
    # rgb is the reference, so its frame is the reference frame of the points
    sv = np.linalg.svd(pts[::2] - pts[::2].mean(axis=0), compute_uv=False) / np.sqrt(20)
    np.testing.assert_allclose(link.spread_m, sv, rtol=1e-9)
    assert link.conditioning == pytest.approx(sv[1] / sv[0])
    assert next(p for p in mon.pairs() if {p.a, p.b} == {"rgb", "ir"}).shared == 0


def test_decimator_keeps_first_frame_per_slot(lab_rig: Rig) -> None:
    d = Decimator(lab_rig, 3)
    period = round(1e9 / 30)
    kept = [k for k in range(30) if d.accept("rgb", 5 * 10**9 + k * period)]
    assert kept == list(range(0, 30, 3))
    ir_period = round(1e9 / 25)  # IR at 25 Hz: one frame per 0.1 s slot, none twice
    kept_ir = [j for j in range(25) if d.accept("ir", 5 * 10**9 + j * ir_period)]
    assert len(kept_ir) == 10
    assert d.frame_of(5 * 10**9 + 29 * period) == 29


def test_live_options_refuse_bad_values() -> None:
    from ballcal.replay import ReplayError

    with pytest.raises(ReplayError, match="target_mm"):
        LiveOptions(target_mm=0.0)
    with pytest.raises(ReplayError, match="decimate"):
        LiveOptions(decimate=0)


def test_clock_offset_is_named(lab_rig: Rig) -> None:
    """Exact detections of a ball moving through the volume; the IR camera's stamps are
    30 ms late (its frames show the ball where it was 30 ms before the stamp): the verdict
    names the clock, the others are ready."""
    mon = LiveMonitor(lab_rig, LiveOptions(solve_every=10**6))
    period = round(1e9 / 30)
    t = np.arange(150) / 30.0
    path = np.stack(
        [0.5 * np.sin(1.3 * t), 0.25 * np.sin(2.1 * t + 0.5), 2.4 + 0.6 * np.sin(0.9 * t)], axis=1
    )
    for k, p in enumerate(path):
        stamp = 10**9 + k * period
        for s in ("rgb", "mono", "ir", "depth"):
            late = 30_000_000 if s == "ir" else 0
            mon.add_observation(s, k, stamp + late, _observation(lab_rig, s, p))
    mon.solve()
    st = mon.status()
    assert st.calibration_error == ""
    ir = st.sensors["ir"]
    assert ir.clock_offset_ms is not None and ir.clock_offset_ms == pytest.approx(30.0, abs=3.0)
    assert "ir: clock looks 30 ms late" in ir.reasons
    assert not ir.ready and not st.all_ready
    assert st.sensors["mono"].clock_offset_ms is None


def test_simulate_live_is_deterministic(tmp_path: Path) -> None:
    """Same arguments, same log: the frames and every live message (the simulator waits
    for the live worker, so its verdicts depend on the frames only)."""
    from mcap.reader import make_reader

    from ballcal.replay.cli import main

    def content(path: Path) -> list[tuple[str, int, bytes]]:
        with open(path, "rb") as f:
            return [
                (ch.topic, m.log_time, m.data)
                for _, ch, m in make_reader(f).iter_messages(log_time_order=False)
            ]

    logs = [tmp_path / "a.mcap", tmp_path / "b.mcap"]
    for log in logs:
        argv = ["simulate", "lab4", "-o", str(log), "--frames", "20", "--seed", "3", "--live"]
        assert main([*argv, "--live-every", "8", "-q"]) == 0
    a, b = (content(p) for p in logs)
    assert any(t == LIVE_STATUS_TOPIC for t, _, _ in a)
    assert a == b


def test_stop_when_ready_ends_the_simulation(tmp_path: Path, capsys: Any) -> None:
    """Loose targets: every sensor is ready early; the simulation stops at the next frame
    (lockstep), writes no frame or ground truth after it, and says so."""
    from ballcal.replay.cli import main

    log = tmp_path / "s.mcap"
    argv = ["simulate", "lab4", "-o", str(log), "--frames", "150", "--stop-when-ready"]
    assert main([*argv, "--target-mm", "30", "--target-deg", "0.6"]) == 0
    err = capsys.readouterr().err
    assert "live: EVERY SENSOR READY at frame" in err
    reader = open_log(log)
    statuses = [json.loads(m.message.message) for m in reader.messages(topics=[LIVE_STATUS_TOPIC])]
    ready = next(s["frame"] for s in statuses if s["all_ready"])
    assert not any(s["all_ready"] for s in statuses if s["frame"] < ready)
    rgb = reader.topics()["/rgb/image"].message_count
    assert ready + 1 <= rgb <= ready + 3 < 150  # the frame being processed, then stop
    last_image = max(m.log_time_ns for m in reader.messages(topics=["/rgb/image"]))
    last_truth = max(m.log_time_ns for m in reader.messages(topics=["/ground_truth/ball"]))
    assert last_truth <= last_image


def test_capture_live_records_everything(tmp_path: Path, capsys: Any) -> None:
    """`ballcal capture --live` on the rig's sim sources: every frame is recorded (the live
    worker never holds the recorder back; what it could not take it skipped and said so),
    and its status goes into the capture log."""
    from ballcal.replay.cli import main

    log = tmp_path / "c.mcap"
    assert main(["capture", "lab4", "-o", str(log), "--frames", "30", "--live"]) == 0
    err = capsys.readouterr().err
    assert "live: " in err
    reader = open_log(log)
    topics = reader.topics()
    rig = reader.require_rig()
    for sensor in rig.sensors:
        assert topics[sensor.topics.image].message_count == 30
    assert topics[LIVE_STATUS_TOPIC].message_count >= 1
    last = [json.loads(m.message.message) for m in reader.messages(topics=[LIVE_STATUS_TOPIC])]
    assert set(last[-1]["sensors"]) == {"rgb", "mono", "ir", "depth"}
