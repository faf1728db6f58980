"""``ballcal check-rig``: every error at once, presets, and rigs it cannot calibrate."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import pytest
import yaml

from ballcal.replay.cli import main
from ballcal.replay.presets import preset_names, resolve_rig
from ballcal.replay.rigviews import view_warnings
from ballcal.schemas import SchemaError
from ballcal.schemas.rig import rig_from_dict
from ballcal.schemas.rigcheck import check_rig_file, rig_errors


def _lab4() -> dict[str, Any]:
    data = yaml.safe_load(resolve_rig("lab4").read_text(encoding="utf-8"))
    assert isinstance(data, dict)
    return data


def _set(doc: dict[str, Any], path: tuple[Any, ...], value: Any) -> None:
    node: Any = doc
    for key in path[:-1]:
        node = node[key]
    if value is _DELETE:
        del node[path[-1]]
    else:
        node[path[-1]] = value


_DELETE = object()

FAULTS: list[tuple[tuple[Any, ...], Any]] = [
    (("extra_top_level",), 1),
    (("ball", "radius_m"), -0.1),
    (("sensors", 0, "frame_rate_hz"), "thirty"),
    (("sensors", 0, "wobble"), True),
    (("sensors", 1, "camera_matrix"), [[620.0, 0.0, 9999.0], [0.0, 620.0, 239.5], [0, 0, 1]]),
    (("sensors", 1, "distortion_coefficients"), [0.1, 0.2]),
    (("sensors", 1, "ref_from_sensor", "t_m"), [0.0, 0.0]),
    (("sensors", 2, "modality"), "sonar"),
    (("sensors", 3, "working_range_m"), [5.0, 1.0]),
    (("sensors", 3, "source"), {"type": "video"}),
]
"""Independent faults of the lab4 rig, in document order."""


def _single_fault_error(path: tuple[Any, ...], value: Any) -> str:
    doc = _lab4()
    _set(doc, path, value)
    with pytest.raises(SchemaError) as info:
        rig_from_dict(doc, "rig.yaml")
    return str(info.value)


def test_every_error_is_reported_once() -> None:
    """The truth: the validator's own message for each fault made alone."""
    expected = [_single_fault_error(p, v) for p, v in FAULTS]
    assert len(set(expected)) == len(FAULTS)
    doc = _lab4()
    for p, v in FAULTS:
        _set(doc, p, v)
    original = copy.deepcopy(doc)
    rig, errors = rig_errors(doc, "rig.yaml")
    assert rig is None
    assert len(errors) == len(expected) and sorted(errors) == sorted(expected)
    assert errors[0] == expected[0]  # the first is what load_rig reports
    assert doc == original  # the caller's document is not touched


@pytest.mark.parametrize("n", range(len(FAULTS)))
def test_one_fault_is_one_error(n: int) -> None:
    doc = _lab4()
    _set(doc, *FAULTS[n])
    rig, errors = rig_errors(doc, "rig.yaml")
    assert rig is None and errors == [_single_fault_error(*FAULTS[n])]


def test_a_valid_rig_has_no_errors_and_is_the_loaded_rig() -> None:
    for name in preset_names():
        from ballcal.schemas import load_rig

        rig, errors = check_rig_file(resolve_rig(name))
        assert errors == [] and rig == load_rig(resolve_rig(name)), name


def test_unreadable_and_invalid_yaml_are_one_error(tmp_path: Path) -> None:
    """Each is load_rig's own message."""
    from ballcal.schemas import load_rig

    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n", encoding="utf-8")
    for path in (bad, tmp_path / "none.yaml", tmp_path):
        with pytest.raises(SchemaError) as info:
            load_rig(path)
        assert check_rig_file(path) == (None, [str(info.value)])


def test_cli_reports_every_error_and_exits_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    doc = _lab4()
    for p, v in FAULTS:
        _set(doc, p, v)
    path = tmp_path / "broken.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    assert main(["check-rig", str(path)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == len(FAULTS) + 1
    assert err[-1] == f"ballcal check-rig: {path}: {len(FAULTS)} errors"
    assert all(line.startswith(f"ballcal check-rig: error: {path}: ") for line in err[:-1])


@pytest.mark.parametrize("name", preset_names())
def test_cli_takes_preset_names_and_shipped_rigs_have_no_warning(
    name: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["check-rig", name, "--strict"]) == 0
    captured = capsys.readouterr()
    assert f"rig {name!r} OK" in captured.out and captured.err == ""


def test_cli_unknown_preset_is_one_line(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["check-rig", "no-such-rig"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown rig preset 'no-such-rig'" in err[0]


def _turned(doc: dict[str, Any], sensor: int, t_m: list[float]) -> None:
    """Point a sensor backwards: pitch 180 deg about its y axis (it looks along -z of the
    reference, which looks along +z: the two views are on opposite sides of z = 0)."""
    doc["sensors"][sensor]["ref_from_sensor"] = {"t_m": t_m, "rpy_deg": [0.0, 180.0, 0.0]}


def test_a_camera_facing_away_shares_no_view(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    doc = _lab4()
    _turned(doc, 2, [0.0, 0.0, 0.0])  # ir at the reference's origin, looking backwards
    rig = rig_from_dict(doc, "turned.yaml")
    warnings = view_warnings(rig)
    assert len(warnings) == 1 and warnings[0].startswith("ir: shares no view with any other")
    path = tmp_path / "turned.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    assert main(["check-rig", str(path)]) == 0  # a warning, not an error
    assert "warning: ir: shares no view" in capsys.readouterr().err
    assert main(["check-rig", str(path), "--strict"]) == 1


def test_a_pair_facing_away_has_no_chain_to_the_reference() -> None:
    doc = _lab4()
    _turned(doc, 2, [-0.3, 0.0, 0.0])  # ir and depth side by side, both looking backwards
    _turned(doc, 3, [0.3, 0.0, 0.0])
    rig = rig_from_dict(doc, "pair.yaml")
    warnings = view_warnings(rig)
    assert [w.split(":")[0] for w in warnings] == ["ir", "depth"]
    assert all("no chain of shared views to the reference rgb" in w for w in warnings)
    assert "shares views only with depth" in warnings[0]
    assert view_warnings(rig) == warnings  # seeded: the same answer every time


def test_a_camera_without_a_nominal_pose_is_named() -> None:
    doc = _lab4()
    del doc["sensors"][1]["ref_from_sensor"]
    warnings = view_warnings(rig_from_dict(doc, "nopose.yaml"))
    assert warnings == [
        "mono: no nominal pose (ref_from_sensor), so its shared views are not checked"
    ]
