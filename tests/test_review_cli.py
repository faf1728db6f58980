"""``ballcal replay``: the command writes the same recording the API does."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from ballcal.replay.cli import main
from ballcal.replay.commands.replay_cmd import load_calibration_file
from ballcal.replay.errors import ReplayError
from ballcal.schemas import Rig, load_rig
from tests.test_review import (
    N_FRAMES,
    ROOT,
    _calibration,
    _centre_m,
    _detected,
    _entities,
    _rows,
    _verify,
    _write_capture,
    _write_centres,
)


@pytest.fixture(scope="module")
def rig() -> Rig:
    return load_rig(ROOT / "rigs" / "lab4.yaml")


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory, rig: Rig) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("replay_cli")
    capture, centres = d / "cap.mcap", d / "cap.centres.mcap"
    _write_capture(capture, rig)
    _write_centres(centres, rig)
    return capture, centres


def _calib_yaml(path: Path, rig: Rig, poses: dict[str, np.ndarray]) -> None:
    ref = rig.sensor(rig.reference).frame_id
    data = {
        "reference": rig.reference,
        "method": "mpw",
        "sensors": {
            name: {
                "parent_frame": ref,
                "child_frame": rig.sensor(name).frame_id,
                "method": "mpw",
                "parent_from_child": m.tolist(),
            }
            for name, m in poses.items()
        },
        "methods": {"spw": {"sensors": {"mono": {"matrix": np.eye(4).tolist()}}}},
    }
    path.write_text(yaml.safe_dump(data), encoding="utf-8")


def test_replay_rrd_with_centres_and_calib(
    tmp_path: Path, rig: Rig, logs: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    poses = _calibration(rig, 0.004)
    calib = tmp_path / "cap.calib.yaml"
    _calib_yaml(calib, rig, poses)
    out = tmp_path / "replay.rrd"
    code = main(
        [
            "replay",
            str(logs[0]),
            "--centres",
            str(logs[1]),
            "--calib",
            str(calib),
            "--rrd",
            str(out),
        ]
    )
    assert code == 0
    assert "wrote" in capsys.readouterr().out
    _verify(out)
    ents = _entities(out)
    assert {"/rgb/image", "/depth/depth", "/mono/ball/circle", "/calibration/mono"} <= ents
    assert "/calibration/spw/mono" in ents
    row = _rows(out, "/calibration/ir")[0]
    np.testing.assert_allclose(
        np.asarray(row["parent_from_child"]).reshape(4, 4), poses["ir"], atol=1e-9, rtol=0
    )
    # ground truth from the capture log's /ground_truth/tf_static
    gt = _rows(out, "/ground_truth/poses/depth")[0]
    depth_pose = rig.sensor("depth").ref_from_sensor
    assert depth_pose is not None
    np.testing.assert_allclose(
        np.asarray(gt["parent_from_child"]).reshape(4, 4), depth_pose.matrix, atol=1e-9
    )
    track = _rows(out, "/centres_3d/ir/track")[0]
    k = rig.sensor_names.index("ir")
    p = np.asarray([_centre_m(i, k) for i in range(N_FRAMES) if _detected(i, k)])
    m = poses["ir"]
    np.testing.assert_allclose(
        track["Points3D:positions"], p @ m[:3, :3].T + m[:3, 3], atol=1e-6, rtol=0
    )


def test_replay_centres_log_alone_uses_nominal_poses(
    tmp_path: Path, rig: Rig, logs: tuple[Path, Path]
) -> None:
    out = tmp_path / "centres.rrd"
    assert main(["replay", str(logs[1]), "--max-frames", "3", "--rrd", str(out)]) == 0
    _verify(out)
    ents = _entities(out)
    assert "/rgb/image" not in ents and "/mono/ball/circle" in ents
    row = _rows(out, "/calibration/mono")[0]
    assert row["method"] == ["nominal"]
    circles = [r for r in _rows(out, "/mono/ball/circle") if r.get("Ellipses2D:centers")]
    assert sorted(r["frame"] for r in circles) == [0, 1, 2]
    log = _rows(out, "/review/log")
    assert "nominal" in log[0]["TextLog:text"][0]


def test_replay_errors(
    tmp_path: Path, logs: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("sensors:\n  lidar:\n    matrix: [[1, 0], [0, 1]]\n", encoding="utf-8")
    out = tmp_path / "x.rrd"
    assert main(["replay", str(logs[0]), "--calib", str(bad), "--rrd", str(out)]) == 1
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "lidar" in err and err.count("\n") == 1
    bad.write_text("sensors:\n  mono:\n    matrix: [[1, 0], [0, 1]]\n", encoding="utf-8")
    assert main(["replay", str(logs[0]), "--calib", str(bad), "--rrd", str(out)]) == 1
    assert "sensors.mono.matrix: expected a finite 4x4 matrix" in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "nope.mcap"), "--rrd", str(out)]) == 1
    assert "nope.mcap: no such log" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(SystemExit):
        main(["replay", str(logs[0])])  # one of --rrd / --spawn / --serve-web is required


def test_replay_reads_calibrate_output_document(
    tmp_path: Path, rig: Rig, logs: tuple[Path, Path]
) -> None:
    """The ``calibrate/output.py`` layout: sensors as a list, per-sensor methods, notes."""
    import json

    final = _calibration(rig, 0.003)
    spw = _calibration(rig, 0.02)
    doc = {
        "ballcal_calibration": 1,
        "reference": "rgb",
        "method": "mpw-refine",
        "sensors": [
            {
                "sensor": name,
                "parent_frame": "rgb",
                "child_frame": rig.sensor(name).frame_id,
                "method": "mpw-refine",
                "parent_from_child": final[name].tolist(),
                "methods": {
                    "spw": {"parent_from_child": spw[name].tolist()},
                    "mpw-refine": {"parent_from_child": final[name].tolist()},
                },
            }
            for name in ("mono", "ir", "depth")
        ],
        "uncalibrated": [],
        "skipped_pairs": [
            {"parent": "ir", "child": "depth", "common_samples": 3, "reason": "too few points"}
        ],
        "warnings": ["ir: trajectory poorly conditioned"],
    }
    calib = tmp_path / "cap.calib.json"
    calib.write_text(json.dumps(doc), encoding="utf-8")
    out = tmp_path / "doc.rrd"
    assert main(["replay", str(logs[1]), "--calib", str(calib), "--rrd", str(out)]) == 0
    row = _rows(out, "/calibration/depth")[0]
    assert row["method"] == ["mpw-refine"]
    np.testing.assert_allclose(
        np.asarray(row["parent_from_child"]).reshape(4, 4), final["depth"], atol=1e-9, rtol=0
    )
    spw_row = _rows(out, "/calibration/spw/depth")[0]
    assert spw_row["Transform3D:child_frame"] == ["depth_spw"]
    np.testing.assert_allclose(
        np.asarray(spw_row["parent_from_child"]).reshape(4, 4), spw["depth"], atol=1e-9, rtol=0
    )
    log = [(r["TextLog:level"][0], r["TextLog:text"][0]) for r in _rows(out, "/review/log")]
    assert ("WARN", "warning: ir: trajectory poorly conditioned") in log
    assert any(level == "WARN" and "ir-depth skipped" in text for level, text in log)

    doc["reference"] = "mono"
    calib.write_text(json.dumps(doc), encoding="utf-8")
    with pytest.raises(ReplayError, match="reference 'mono' differs"):
        load_calibration_file(calib, rig)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_replay_serve_web_until_interrupted(
    monkeypatch: pytest.MonkeyPatch, logs: tuple[Path, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    """--serve-web starts the gRPC server and web viewer, streams, then serves until Ctrl-C."""
    import ballcal.replay.commands.replay_cmd as cmd

    def interrupt(_s: float) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(cmd.time, "sleep", interrupt)
    grpc_port, web_port = _free_port(), _free_port()
    args = ["replay", str(logs[1]), "--max-frames", "2", "--serve-web"]
    code = main([*args, "--port", str(grpc_port), "--web-port", str(web_port)])
    assert code == 0
    out = capsys.readouterr()
    assert f"127.0.0.1:{grpc_port}" in out.out or f"localhost:{grpc_port}" in out.out
    assert f"http://localhost:{web_port}" in out.out
    assert "stopped serving" in out.err
