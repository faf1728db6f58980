"""Rig YAML: round trips and one clear error per kind of bad input."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from ballcal.schemas import (
    DistortionModel,
    Modality,
    SchemaError,
    SourceType,
    dump_rig,
    load_rig,
    parse_rig,
    rig_from_dict,
    rig_to_dict,
)

BASE: dict[str, Any] = {
    "name": "t",
    "reference": "cam",
    "ball": {"radius_m": 0.1},
    "sensors": [
        {
            "name": "cam",
            "modality": "rgb",
            "resolution": [640, 480],
            "camera_matrix": [[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]],
            "distortion_model": "plumb_bob",
            "distortion_coefficients": [0.1, -0.2, 0.0, 0.0, 0.0],
        },
        {
            "name": "dep",
            "modality": "depth",
            "resolution": [320, 240],
            "camera_matrix": [250.0, 0.0, 160.0, 0.0, 250.0, 120.0, 0.0, 0.0, 1.0],
            "ref_from_sensor": {"t_m": [0.2, 0.0, 0.0], "rpy_deg": [0.0, 10.0, 0.0]},
        },
    ],
}


def _rig(**changes: Any) -> dict[str, Any]:
    data = copy.deepcopy(BASE)
    for dotted, value in changes.items():
        node: Any = data
        keys = dotted.split("__")
        for k in keys[:-1]:
            node = node[int(k)] if k.isdigit() else node[k]
        last = keys[-1]
        if value is _DELETE:
            del node[int(last) if last.isdigit() else last]
        else:
            node[int(last) if last.isdigit() else last] = value
    return data


_DELETE = object()


def _error(data: Any, origin: str = "rig.yaml") -> str:
    with pytest.raises(SchemaError) as info:
        rig_from_dict(data, origin=origin)
    return str(info.value)


@pytest.mark.parametrize("modality", [m for m in Modality if m.is_camera])
@pytest.mark.parametrize("model", list(DistortionModel))
def test_round_trip_every_modality_and_distortion_model(
    modality: Modality, model: DistortionModel
) -> None:
    n = max(model.n_coefficients)
    coeffs = [0.01 * (i + 1) for i in range(n)] if model is not DistortionModel.NONE else []
    data = _rig(
        sensors__1__modality=modality.value,
        sensors__1__distortion_model=model.value,
        sensors__1__distortion_coefficients=coeffs,
    )
    rig = rig_from_dict(data)
    again = parse_rig(dump_rig(rig))
    assert again == rig
    s = again.sensor("dep")
    assert s.modality is modality
    assert s.distortion_model is model
    np.testing.assert_array_equal(s.distortion_coefficients, coeffs)


@pytest.mark.parametrize("stype", list(SourceType))
def test_round_trip_every_source_type(stype: SourceType) -> None:
    options = {
        SourceType.SIM: {},
        SourceType.DEVICE: {"device": 0},
        SourceType.VIDEO: {"path": "a.mp4"},
        SourceType.IMAGES: {"path": "frames/", "pattern": "*.png"},
        SourceType.REALSENSE: {"serial": "123"},
    }[stype]
    rig = rig_from_dict(_rig(sensors__0__source={"type": stype.value, **options}))
    again = parse_rig(dump_rig(rig))
    assert again == rig
    src = again.sensor("cam").source
    assert src is not None and src.type is stype and dict(src.options) == options


def test_pose_conventions_match_scipy() -> None:
    rig = rig_from_dict(BASE)
    pose = rig.sensor("dep").ref_from_sensor
    assert pose is not None
    expected = Rotation.from_euler("xyz", [0.0, 10.0, 0.0], degrees=True).as_matrix()
    np.testing.assert_allclose(pose.matrix[:3, :3], expected, atol=1e-12)
    np.testing.assert_allclose(pose.matrix[:3, 3], [0.2, 0.0, 0.0])
    np.testing.assert_allclose(pose.rpy_deg, [0.0, 10.0, 0.0], atol=1e-9)


def test_defaults_are_filled() -> None:
    rig = rig_from_dict(BASE)
    cam = rig.sensor("cam")
    assert cam.topics.image == "/cam/image"
    assert rig.sensor("dep").topics.image == "/dep/depth"
    assert cam.topics.ball == "/cam/ball"
    assert cam.frame_id == "cam"
    assert cam.frame_rate_hz == 30.0


@pytest.mark.parametrize(
    ("data", "fragments"),
    [
        (_rig(extra_key=1), ["rig.yaml", "extra_key", "unknown key"]),
        (_rig(sensors__0__colour=1), ["sensors[0].colour", "unknown key"]),
        (_rig(ball=_DELETE), ["rig.yaml", "ball", "missing required key"]),
        (_rig(sensors__1__modality=_DELETE), ["sensors[1].modality", "missing"]),
        (_rig(ball__radius_m=-0.1), ["ball.radius_m", "positive"]),
        (_rig(ball__radius_m=0), ["ball.radius_m", "positive"]),
        (_rig(ball__radius_m="big"), ["ball.radius_m", "expected a number", "str"]),
        (_rig(reference="nope"), ["reference", "cam, dep", "'nope'"]),
        (
            _rig(sensors__0__camera_matrix=[[1, 0, 0], [0, 1, 0]]),
            ["camera_matrix", "3x3", "2 rows"],
        ),
        (_rig(sensors__0__camera_matrix=[1, 2, 3]), ["camera_matrix", "3x3"]),
        (
            _rig(sensors__0__camera_matrix=[[500, 0, 1], [0, 500, 1], [0, 1, 1]]),
            ["camera_matrix", "last row [0, 0, 1]"],
        ),
        (_rig(sensors__0__camera_matrix=[[-5, 0, 1], [0, 500, 1], [0, 0, 1]]), ["positive focal"]),
        (_rig(sensors__0__resolution=[640]), ["sensors[0].resolution", "[width, height]"]),
        (_rig(sensors__0__resolution=[640, 0]), ["sensors[0].resolution[1]", "positive integer"]),
        (
            _rig(sensors__0__modality="radar"),
            ["sensors[0].modality", "rgb, mono, ir, depth, rgbd, lidar3d, lidar2d"],
        ),
        (
            _rig(sensors__0__distortion_coefficients=[0.1, 0.2]),
            ["distortion_coefficients", "4 or 5"],
        ),
        (_rig(sensors__0__distortion_model="fancy"), ["distortion_model", "plumb_bob"]),
        (_rig(sensors__1__name="cam"), ["sensors[1].name", "unique"]),
        (_rig(sensors=[]), ["sensors", "non-empty list"]),
        (_rig(sensors__0__camera_matrix=_DELETE), ["sensors[0].camera_matrix", "missing"]),
        (_rig(sensors__1__ref_from_sensor={"t_m": [0, 0]}), ["ref_from_sensor.t_m", "3 numbers"]),
        (
            _rig(sensors__1__ref_from_sensor={"t_m": [0, 0, 0]}),
            ["ref_from_sensor", "exactly one of rpy_deg, rpy_rad, quat_xyzw"],
        ),
        (
            _rig(sensors__1__ref_from_sensor={"t_m": [0, 0, 0], "quat_xyzw": [0, 0, 0, 2]}),
            ["quat_xyzw", "unit quaternion"],
        ),
        (_rig(sensors__0__source={"type": "ftp"}), ["source.type", "sim, device"]),
        (_rig(sensors__0__source={"type": "video"}), ["source.path", "missing"]),
        (_rig(sensors__0__source={"type": "sim", "fps": 3}), ["source.fps", "unknown key"]),
        (_rig(sensors__0__working_range_m=[5, 1]), ["working_range_m", "0 < min < max"]),
        (_rig(sensors__0__frame_rate_hz=float("nan")), ["frame_rate_hz", "finite"]),
        (_rig(sensors__0__name="a/b"), ["sensors[0].name", "without '/'"]),
        ([1, 2], ["rig.yaml", "expected a mapping", "list"]),
        (_rig(sensors__1__frame_id="cam"), ["sensors[1].frame_id", "unique frame id"]),
        (
            _rig(sensors__0__ref_from_sensor={"t_m": [0.3, 0, 0], "rpy_deg": [0, 0, 10]}),
            ["sensors[0].ref_from_sensor", "identity for the reference sensor"],
        ),
    ],
)
def test_validation_errors_name_file_key_and_expectation(data: Any, fragments: list[str]) -> None:
    message = _error(data)
    assert message.startswith("rig.yaml")
    for fragment in fragments:
        assert fragment in message, f"{fragment!r} not in {message!r}"


def test_load_rig_names_missing_file(tmp_path: Path) -> None:
    with pytest.raises(SchemaError, match=r"nope\.yaml: rig file not found"):
        load_rig(tmp_path / "nope.yaml")


def test_binary_file_names_file(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    p.write_bytes(b"\x89MCAP0\r\n\xff\xfe\x00")
    with pytest.raises(SchemaError, match=r"x\.mcap: not a rig YAML file"):
        load_rig(p)


def test_invalid_yaml_names_file(tmp_path: Path) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("reference: [unclosed\n")
    with pytest.raises(SchemaError, match=r"bad\.yaml: not valid YAML"):
        load_rig(p)


def test_ros_camera_info_file(tmp_path: Path) -> None:
    cam = {
        "image_width": 800,
        "image_height": 600,
        "camera_name": "c",
        "camera_matrix": {"rows": 3, "cols": 3, "data": [600, 0, 400, 0, 600, 300, 0, 0, 1]},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0.1, 0.01, 0, 0, 0]},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": [1, 0, 0, 0, 1, 0, 0, 0, 1]},
        "projection_matrix": {
            "rows": 3,
            "cols": 4,
            "data": [600, 0, 400, 0, 0, 600, 300, 0, 0, 0, 1, 0],
        },
    }
    (tmp_path / "cam.yaml").write_text(yaml.safe_dump(cam))
    data = _rig()
    s0 = data["sensors"][0]
    for k in ("resolution", "camera_matrix", "distortion_model", "distortion_coefficients"):
        del s0[k]
    s0["camera_info_file"] = "cam.yaml"
    (tmp_path / "rig.yaml").write_text(yaml.safe_dump(data))
    rig = load_rig(tmp_path / "rig.yaml")
    s = rig.sensor("cam")
    assert (s.width_px, s.height_px) == (800, 600)
    np.testing.assert_array_equal(
        s.camera_matrix, np.array(cam["camera_matrix"]["data"]).reshape(3, 3)
    )
    np.testing.assert_array_equal(s.distortion_coefficients, [0.1, 0.01, 0, 0, 0])


def test_opencv_camera_file(tmp_path: Path) -> None:
    import cv2

    path = tmp_path / "ocv.yaml"
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    k = np.array([[700.0, 0, 320], [0, 710.0, 240], [0, 0, 1]])
    fs.write("image_width", 640)
    fs.write("image_height", 480)
    fs.write("camera_matrix", k)
    fs.write("distortion_coefficients", np.array([[0.05, -0.02, 0.001, 0.0, 0.003]]))
    fs.release()
    data = _rig()
    s0 = data["sensors"][0]
    for key in ("resolution", "camera_matrix", "distortion_model", "distortion_coefficients"):
        del s0[key]
    s0["camera_info_file"] = str(path)
    rig = rig_from_dict(data)
    np.testing.assert_allclose(rig.sensor("cam").camera_matrix, k)
    np.testing.assert_allclose(
        rig.sensor("cam").distortion_coefficients, [0.05, -0.02, 0.001, 0.0, 0.003]
    )


def test_camera_file_and_inline_intrinsics_conflict(tmp_path: Path) -> None:
    (tmp_path / "c.yaml").write_text("image_width: 1\n")
    data = _rig(sensors__0__camera_info_file=str(tmp_path / "c.yaml"))
    assert "not both" in _error(data)


def test_rig_to_dict_is_yaml_safe() -> None:
    rig = rig_from_dict(BASE)
    text = yaml.safe_dump(rig_to_dict(rig))
    assert rig_from_dict(yaml.safe_load(text)) == rig
