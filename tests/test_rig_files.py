"""Bad rig files through the CLI: exit 1, one line naming the file and the problem, no traceback.

Huge numbers, files that are not regular (devices, FIFOs, directories) or too large,
YAML alias bombs and deep nesting, camera files that are not camera files, rigs
embedded in logs that name files, and rigs ``check-rig`` used to accept that fail later.
"""

from __future__ import annotations

import copy
import os
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from ballcal.replay.cli import main
from ballcal.schemas import LogWriter, SchemaError, load_rig, parse_rig
from ballcal.schemas.topics import RIG_METADATA
from tests.conftest import RIGS

LAB = yaml.safe_load((RIGS / "lab4.yaml").read_text(encoding="utf-8"))


def _check_rig(path: Path | str, capsys: pytest.CaptureFixture[str]) -> str:
    """Run ``ballcal check-rig PATH``; assert the one-line error contract; return the line."""
    capsys.readouterr()
    code = main(["check-rig", str(path)])
    captured = capsys.readouterr()
    err = captured.err
    assert code == 1, (captured.out, err)
    assert err.count("\n") == 1 and err.startswith("ballcal check-rig: error: "), err
    assert "Traceback" not in err
    assert str(path) in err
    return err.strip()


def _write(tmp_path: Path, data: Any, name: str = "rig.yaml") -> Path:
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else yaml.safe_dump(data), encoding="utf-8")
    return p


def _lab(**changes: Any) -> dict[str, Any]:
    """lab4 with ``changes``: ``"sensors.1.resolution"`` -> value (dotted key paths)."""
    data = copy.deepcopy(LAB)
    for dotted, value in changes.items():
        node: Any = data
        keys = dotted.split(".")
        for k in keys[:-1]:
            node = node[int(k)] if k.isdigit() else node[k]
        node[int(keys[-1]) if keys[-1].isdigit() else keys[-1]] = value
    return data


def test_huge_integer_is_a_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    text = (RIGS / "lab4.yaml").read_text().replace("radius_m: 0.12", "radius_m: 1" + "0" * 400)
    err = _check_rig(_write(tmp_path, text), capsys)
    assert "ball.radius_m" in err and "finite number" in err and len(err) < 300


def test_integer_too_long_to_convert(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    text = (RIGS / "lab4.yaml").read_text().replace("radius_m: 0.12", "radius_m: 1" + "0" * 5000)
    assert "not valid YAML" in _check_rig(_write(tmp_path, text), capsys)


def test_huge_resolution_integer(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _check_rig(_write(tmp_path, _lab(**{"sensors.1.resolution": [10**30, 480]})), capsys)
    assert "sensors[1].resolution[0]" in err and "at most 16384" in err


@pytest.mark.parametrize("target", ["/dev/zero", "/dev/null", "dir", "fifo"])
def test_not_a_regular_file(
    target: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    if target == "dir":
        path = str(tmp_path)
    elif target == "fifo":
        path = str(tmp_path / "rig.fifo")
        os.mkfifo(path)
    else:
        path = target
    t0 = time.monotonic()
    err = _check_rig(path, capsys)
    assert time.monotonic() - t0 < 5.0
    assert "not a regular file" in err or "rig file" in err


def test_file_too_large_is_refused_unread(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    p = tmp_path / "big.yaml"
    with open(p, "wb") as f:
        f.truncate(1 << 30)  # sparse 1 GiB
    err = _check_rig(p, capsys)
    assert "limit" in err and "1048576" in err


def test_alias_bomb_is_refused_quickly(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    prev = "a"
    for name in "bcdefghi":
        lines.append(f"{name}: &{name} [" + ", ".join([f"*{prev}"] * 9) + "]")
        prev = name
    t0 = time.monotonic()
    err = _check_rig(_write(tmp_path, "\n".join(lines) + "\n"), capsys)
    assert time.monotonic() - t0 < 5.0
    assert "aliases are not allowed" in err and "line 2" in err


def test_deep_nesting_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    err = _check_rig(_write(tmp_path, "[" * 200_000 + "]" * 200_000), capsys)
    assert "nested more than" in err


def test_yaml_error_shows_no_file_content(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    err = _check_rig(_write(tmp_path, "secret_token_123: [unclosed\n"), capsys)
    assert "not valid YAML" in err and "line" in err
    assert "secret_token_123" not in err


def _with_camera_file(cam: str) -> dict[str, Any]:
    data = copy.deepcopy(LAB)
    s = data["sensors"][1]
    for key in ("resolution", "camera_matrix", "distortion_model", "distortion_coefficients"):
        s.pop(key, None)
    s["camera_info_file"] = cam
    return data


def test_camera_file_that_is_not_one_shows_no_content(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    secret = tmp_path / "notes.txt"
    secret.write_text("root:x:0:0:secret_password_line\nsecond line of the secret\n")
    err = _check_rig(_write(tmp_path, _with_camera_file("notes.txt")), capsys)
    assert "sensors[1].camera_info_file" in err and "not a camera YAML file" in err
    assert "secret" not in err.replace(str(secret), "")


def test_camera_file_fifo_does_not_hang(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    os.mkfifo(tmp_path / "cam.yaml")
    t0 = time.monotonic()
    err = _check_rig(_write(tmp_path, _with_camera_file("cam.yaml")), capsys)
    assert time.monotonic() - t0 < 5.0 and "FIFO" in err


def test_camera_file_resolves_relative_to_the_rig_folder(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    cam = {
        "image_width": 752,
        "image_height": 480,
        "camera_matrix": {"rows": 3, "cols": 3, "data": [620, 0, 375.5, 0, 620, 239.5, 0, 0, 1]},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": [0, 0, 0, 0, 0]},
    }
    rig_dir = tmp_path / "rigs"
    rig_dir.mkdir()
    (rig_dir / "cam.yaml").write_text(yaml.safe_dump(cam))
    rig = _write(rig_dir, _with_camera_file("cam.yaml"))
    monkeypatch.chdir(tmp_path)  # not the rig's folder
    assert load_rig(rig).sensor("mono").width_px == 752


def _log_with_embedded_rig(path: Path, rig_yaml: str) -> Path:
    with LogWriter(path, kind="capture") as w:
        w.add_metadata(RIG_METADATA, {"yaml": rig_yaml, "name": "lab4"})
    return path


@pytest.mark.parametrize("command", ["info", "run", "detect"])
def test_rig_embedded_in_a_log_reads_no_file(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _log_with_embedded_rig(
        tmp_path / "evil.mcap", yaml.safe_dump(_with_camera_file("/etc/passwd"))
    )
    code = main([command, str(log)])
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and "Traceback" not in err, err
    assert "evil.mcap (embedded rig): sensors[1].camera_info_file" in err
    assert "root:x:" not in err and "/bin/" not in err


def test_embedded_rig_api_refuses_camera_files() -> None:
    text = yaml.safe_dump(_with_camera_file("/etc/passwd"))
    with pytest.raises(SchemaError, match="no camera_info_file in a rig embedded in a log"):
        parse_rig(text, origin="x (embedded rig)", files_allowed=False)


@pytest.mark.parametrize(
    ("changes", "fragments"),
    [
        ({"sensors.1.resolution": [0, 480]}, ["sensors[1].resolution[0]", "positive integer"]),
        ({"sensors.1.resolution": [-752, 480]}, ["sensors[1].resolution[0]", "positive"]),
        ({"sensors.1.resolution": [100_000, 480]}, ["resolution[0]", "at most 16384"]),
        ({"sensors.1.frame_rate_hz": 0}, ["sensors[1].frame_rate_hz", "positive"]),
        ({"sensors.1.frame_rate_hz": 1e7}, ["sensors[1].frame_rate_hz", "<= 1000"]),
        (
            {"sensors.1.camera_matrix": [[1e-9, 0, 376], [0, 1e-9, 240], [0, 0, 1]]},
            ["sensors[1].camera_matrix", "at least 1 pixel"],
        ),
        (
            {"sensors.1.camera_matrix": [[0, 0, 376], [0, 0, 240], [0, 0, 1]]},
            ["sensors[1].camera_matrix", "positive focal lengths"],
        ),
        (
            {"sensors.1.camera_matrix": [[620, 0, 1e5], [0, 620, 240], [0, 0, 1]]},
            ["sensors[1].camera_matrix", "principal point", "inside the 752x480 image"],
        ),
        (
            {"sensors.1.camera_matrix": [[1e12, 0, 376], [0, 1e12, 240], [0, 0, 1]]},
            ["camera_matrix[0][0]", "magnitude at most"],
        ),
        ({"sensors.1.name": "rgb"}, ["sensors[1].name", "unique sensor name"]),
        (
            {"sensors.1.topics": {"image": "/rgb/image"}},
            ["sensors[1].topics", "image topic of its own", "/rgb/image"],
        ),
        (
            {"sensors.1.topics": {"ball": "/ground_truth/ball"}},
            ["sensors[1].topics", "reserved /ground_truth/ball"],
        ),
        (
            {"sensors.1.ref_from_sensor": {"t_m": [0.4, 0, 0], "quat_xyzw": [0, 0, 0.5, 0.5]}},
            ["quat_xyzw", "unit quaternion"],
        ),
        (
            {"sensors.1.ref_from_sensor": {"t_m": [1e8, 0, 0], "rpy_deg": [0, 0, 0]}},
            ["ref_from_sensor.t_m[0]", "magnitude at most"],
        ),
        ({"ball.radius_m": 1e-6}, ["ball.radius_m", ">= 0.005"]),
        ({"ball.radius_m": 1000.0}, ["ball.radius_m", "<= 1"]),
        (
            {"sensors.1.working_range_m": [1e-9, 2e-9]},
            ["sensors[1].working_range_m", "larger than the ball radius"],
        ),
        ({"sensors.0.modality": "lidar3d"}, ["sensors[0].resolution", "lidar3d"]),
    ],
)
def test_check_rig_catches_what_fails_later(
    changes: dict[str, Any],
    fragments: list[str],
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    err = _check_rig(_write(tmp_path, _lab(**changes)), capsys)
    for fragment in fragments:
        assert fragment in err, f"{fragment!r} not in {err!r}"
