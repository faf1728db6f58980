"""replay.centres and the `ballcal paths` / `ballcal calibrate` commands on real MCAP files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from ballcal.calibrate import simulate_tracks
from ballcal.calibrate.transforms import rotation_angle_rad
from ballcal.replay.centres import load_centres
from ballcal.replay.cli import main
from ballcal.replay.errors import ReplayError
from ballcal.schemas import LogWriter, Rig, SchemaError, open_log
from ballcal.schemas.gen import ballcal_pb2 as pb


def _write_centres(path: Path, rig: Rig, *, n: int = 80, seed: int = 0, detected: bool = True):  # type: ignore[no-untyped-def]
    truth = {s.name: s.ref_from_sensor.matrix for s in rig.sensors if s.ref_from_sensor}
    tracks, _ = simulate_tracks(truth, n_points=n, noise_m=0.004, outlier_fraction=0.04, seed=seed)
    with LogWriter(path, rig, kind="centres") as w:
        for name, t in tracks.items():
            topic = rig.sensor(name).topics.ball
            for i in range(len(t)):
                msg = pb.BallObservation(
                    sensor=name,
                    source_stamp_ns=int(t.stamps_ns[i]),
                    frame_index=int(t.frame_index[i]),  # type: ignore[index]
                    detected=detected,
                    centre_m=list(t.centres_m[i]),
                    covariance_m2=list(t.covariances_m2[i].reshape(-1)),  # type: ignore[index]
                    frame_id=name,
                )
                w.write(topic, msg, int(t.stamps_ns[i]))
            # an undetected frame must be ignored
            w.write(topic, pb.BallObservation(sensor=name, detected=False), 5)
    return truth, tracks


def test_load_centres_round_trip(tmp_path: Path, lab_rig: Rig) -> None:
    path = tmp_path / "c.mcap"
    _, tracks = _write_centres(path, lab_rig)
    loaded = load_centres(path)
    assert list(loaded) == lab_rig.sensor_names
    for name, t in tracks.items():
        np.testing.assert_array_equal(loaded[name].stamps_ns, t.stamps_ns)
        np.testing.assert_allclose(loaded[name].centres_m, t.centres_m)
        np.testing.assert_allclose(loaded[name].covariances_m2, t.covariances_m2)  # type: ignore[arg-type]


def test_partial_covariances_are_reported_not_hidden(
    tmp_path: Path, lab_rig: Rig, capsys: pytest.CaptureFixture[str]
) -> None:
    """A sensor with some detections lacking a covariance is loaded unweighted, and said so."""
    path = tmp_path / "c.mcap"
    _, tracks = _write_centres(path, lab_rig)
    # rewrite with mono's every 5th detection missing its covariance
    mixed = tmp_path / "mixed.mcap"
    with LogWriter(mixed, lab_rig, kind="centres") as w:
        for name, t in tracks.items():
            for i in range(len(t)):
                msg = pb.BallObservation(
                    sensor=name,
                    source_stamp_ns=int(t.stamps_ns[i]),
                    frame_index=int(t.frame_index[i]),
                    detected=True,
                    centre_m=list(t.centres_m[i]),
                    frame_id=name,
                )
                if name != "mono" or i % 5:
                    msg.covariance_m2.extend(t.covariances_m2[i].reshape(-1))
                w.write(lab_rig.sensor(name).topics.ball, msg, int(t.stamps_ns[i]))
    said: list[str] = []
    loaded = load_centres(mixed, warn=said.append)
    n_missing = len(range(0, len(tracks["mono"]), 5))
    assert said == [
        f"{mixed}: mono: {n_missing} of {len(tracks['mono'])} detections carry no covariance; "
        "mono is calibrated without per-point weights"
    ]
    assert loaded["mono"].covariances_m2 is None
    assert all(loaded[n].covariances_m2 is not None for n in loaded if n != "mono")
    assert load_centres(path, warn=said.append) and len(said) == 1  # complete log: silent
    out = tmp_path / "calib.yaml"
    assert main(["calibrate", str(mixed), "-o", str(out)]) == 0
    captured = capsys.readouterr()
    assert f"warning: {said[0]}" in captured.err
    doc = yaml.safe_load(out.read_text())
    assert any("mono: no per-point covariances" in w for w in doc["warnings"])


def test_load_centres_errors(tmp_path: Path, lab_rig: Rig) -> None:
    empty = tmp_path / "none.mcap"
    _write_centres(empty, lab_rig, n=5, detected=False)
    with pytest.raises(ReplayError, match="no detected ball observations"):
        load_centres(empty)
    capture = tmp_path / "cap.mcap"
    with LogWriter(capture, lab_rig, kind="capture"):
        pass
    with pytest.raises(SchemaError, match="'capture' log; expected a centres log"):
        load_centres(capture)
    bare = tmp_path / "bare.mcap"
    with LogWriter(bare, lab_rig, kind="centres"):
        pass
    with pytest.raises(ReplayError, match="no ball-observation topics"):
        load_centres(bare)


def test_paths_command_json_and_table(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["paths", "6", "--json"]) == 0
    row = json.loads(capsys.readouterr().out)
    assert row == {"N": 6, "per_length": [1, 4, 12, 24, 24], "per_sensor": 65, "full_total": 325}
    assert main(["paths", "10", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["full_total"] == 986409
    assert main(["paths", "5", "--max-length", "2", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["per_length"] == [1, 3, 0, 0]
    assert main(["paths", "8"]) == 0
    out = capsys.readouterr().out
    assert "13,699" in out and "720" in out
    assert main(["paths", "2"]) == 1
    assert "N >= 3" in capsys.readouterr().err


def test_calibrate_command_yaml_json_log(
    tmp_path: Path, lab_rig: Rig, capsys: pytest.CaptureFixture[str]
) -> None:
    centres = tmp_path / "c.mcap"
    truth, _ = _write_centres(centres, lab_rig, n=100, seed=2)
    out = tmp_path / "calib.yaml"
    log = tmp_path / "calib.mcap"
    code = main(["calibrate", str(centres), "-o", str(out), "--method", "spw", "--log", str(log)])
    assert code == 0
    report = capsys.readouterr().out
    assert "Table 7" in report and "static_transform_publisher" in report
    doc = yaml.safe_load(out.read_text())
    assert doc["reference"] == "rgb" and doc["method"] == "spw"
    by_name = {s["sensor"]: s for s in doc["sensors"]}
    assert set(by_name) == {"mono", "ir", "depth"}
    for name, s in by_name.items():
        m = np.array(s["parent_from_child"])
        assert s["parent_frame"] == "rgb" and s["child_frame"] == name
        np.testing.assert_allclose(m[:3, 3], s["t_m"], atol=1e-8)
        deg = np.degrees(rotation_angle_rad(m[:3, :3], truth[name][:3, :3]))
        assert deg < 0.5 and np.linalg.norm(m[:3, 3] - truth[name][:3, 3]) < 0.02
        assert lab_rig.sensor(name).ref_from_sensor is not None
        rpy_truth = lab_rig.sensor(name).ref_from_sensor.rpy_deg  # type: ignore[union-attr]
        np.testing.assert_allclose(s["rpy_deg"], rpy_truth, atol=0.5)  # [roll, pitch, yaw]
        assert s["points_used"] > 80 and s["residuals"]["rms_mm"] < 20
        assert set(s["methods"]) == {"spw", "mpw", "mpw-refine"}
    assert len(doc["tf2_static_transform_publisher"]) == 3
    reader = open_log(log)
    assert reader.kind == "calibration"
    msgs = list(reader.messages(topics=["/calibration"]))
    assert len(msgs) == 1 and len(msgs[0].message.sensors) == 3
    assert msgs[0].message.sensors[0].method == "spw"

    assert main(["calibrate", str(centres), "--json", "--quiet", "--paths", "length2"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["parameters"]["paths"] == "length2"

    assert main(["calibrate", str(centres), "--paths", "bogus", "--quiet"]) == 1
    assert "unknown path strategy 'bogus'" in capsys.readouterr().err
    assert main(["calibrate", str(tmp_path / "missing.mcap")]) == 1
