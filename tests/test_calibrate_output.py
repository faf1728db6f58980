"""Calibration documents, tf2 lines and the Calibration message against independent conventions."""

from __future__ import annotations

import json
import shlex

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

from ballcal.calibrate import CalibrationOptions, calibrate_rig, simulate_tracks
from ballcal.calibrate.output import (
    calibration_document,
    pose_fields,
    report_table,
    tf2_commands,
    to_json,
    to_yaml,
)
from ballcal.calibrate.transforms import from_xyz_rpy
from ballcal.replay.centres import calibration_message
from ballcal.schemas import Pose, Rig

BASE = CalibrationOptions(method="mpw-refine", association="stamps", refine_rule="paper")


def _result(rig: Rig):  # type: ignore[no-untyped-def]
    truth = {s.name: s.ref_from_sensor.matrix for s in rig.sensors if s.ref_from_sensor}
    tracks, _ = simulate_tracks(truth, n_points=60, noise_m=0.003, seed=11)
    frame_ids = {s.name: f"{s.name}_optical" for s in rig.sensors}
    return calibrate_rig(tracks, rig.reference, BASE, frame_ids=frame_ids), truth


def test_pose_fields_match_scipy_and_rig_conventions() -> None:
    m = from_xyz_rpy(0.1, -0.2, 0.3, np.radians(30), np.radians(-20), np.radians(10))
    f = pose_fields(m)
    # paper (φ, θ, ψ) = (yaw 30, pitch -20, roll 10) -> rpy_deg [roll, pitch, yaw]
    np.testing.assert_allclose(f["rpy_deg"], [10.0, -20.0, 30.0], atol=1e-6)
    np.testing.assert_allclose(
        Rotation.from_euler("xyz", f["rpy_deg"], degrees=True).as_matrix(), m[:3, :3], atol=1e-9
    )
    q = np.array(f["quat_xyzw"])
    ref = np.array(Pose.from_matrix(m).quat_xyzw)
    assert min(np.abs(q - ref).max(), np.abs(q + ref).max()) < 1e-9
    np.testing.assert_allclose(f["parent_from_child"], m, atol=1e-11)
    np.testing.assert_allclose(f["t_m"], [0.1, -0.2, 0.3])


def test_document_yaml_json_tf2(lab_rig: Rig) -> None:
    res, truth = _result(lab_rig)
    doc = calibration_document(res, source="x.mcap")
    assert yaml.safe_load(to_yaml(res, source="x.mcap")) == json.loads(
        to_json(res, source="x.mcap")
    )
    assert doc["source"] == "x.mcap" and doc["reference"] == "rgb"
    for s in doc["sensors"]:
        assert s["parent_frame"] == "rgb_optical" and s["child_frame"] == f"{s['sensor']}_optical"
        m = np.array(s["parent_from_child"])
        assert np.linalg.norm(m[:3, 3] - truth[s["sensor"]][:3, 3]) < 0.01
        assert s["method"] == "mpw-refine" and s["points_used"] == s["table7"]["total_points"][2]
    lines = tf2_commands(res)
    assert len(lines) == 3
    for line, s in zip(lines, doc["sensors"], strict=True):
        argv = shlex.split(line)
        assert argv[:4] == ["ros2", "run", "tf2_ros", "static_transform_publisher"]
        opts = dict(zip(argv[4::2], argv[5::2], strict=True))
        np.testing.assert_allclose([float(opts[f"--{k}"]) for k in "xyz"], s["t_m"], atol=1e-6)
        q = [float(opts[f"--q{k}"]) for k in "xyzw"]
        np.testing.assert_allclose(q, s["quat_xyzw"], atol=1e-8)
        assert opts["--frame-id"] == "rgb_optical"
        assert opts["--child-frame-id"] == s["child_frame"]
    text = report_table(res)
    assert all(name in text for name in ("mono", "ir", "depth", "Table 7"))


def test_calibration_message(lab_rig: Rig) -> None:
    res, _ = _result(lab_rig)
    msg = calibration_message(res, source_log="c.mcap", stamp_ns=7)
    assert msg.stamp_ns == 7 and msg.reference == "rgb" and msg.source_log == "c.mcap"
    assert json.loads(msg.parameters_json)["method"] == "mpw-refine"
    assert [s.child_frame for s in msg.sensors] == ["mono_optical", "ir_optical", "depth_optical"]
    for s in msg.sensors:
        final = res.sensors[s.child_frame.removesuffix("_optical")]
        np.testing.assert_allclose(np.array(s.parent_from_child).reshape(4, 4), final.final)
        assert s.points_used == final.points_used["mpw-refine"]
        assert s.residual_rms_m == final.residuals["mpw-refine"].rms_m


def test_yaml_tf2_lines_are_plain_copyable_strings(lab_rig: Rig) -> None:
    """Each tf2 command is one YAML line ``- ros2 run …`` holding the whole command (not a
    flow list folded over several lines), and reads back equal to ``tf2_commands``."""
    res, _ = _result(lab_rig)
    text = to_yaml(res, source="x.mcap")
    lines = text.splitlines()
    start = lines.index("tf2_static_transform_publisher:")
    body = lines[start + 1 : start + 4]
    assert body == [f"- {line}" for line in tf2_commands(res)]
    for line in body:
        assert len(line) > 120  # long enough that the old 120-column folding split it
    assert sum(line.startswith("- ros2 run") for line in lines) == 3
