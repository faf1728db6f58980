"""A camera's ``detect:`` block in the rig: parsed and round-tripped by the rig schema,
applied over ``--detect-config`` for that sensor alone (``detect.sensor_config``), checked
by ``check-rig``, and refused in one line when bad."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import pytest
import yaml

from ballcal.detect import DetectConfig, DetectError, PerModality, sensor_config
from ballcal.replay.cli import main
from ballcal.schemas import SchemaError, load_rig
from ballcal.schemas.rig import Modality, rig_from_dict, rig_to_dict
from tests.conftest import RIGS


def _with_block(block: dict[str, Any], sensor: str = "mono", name: str = "lab4.yaml") -> Any:
    data = rig_to_dict(load_rig(RIGS / name))
    for s in data["sensors"]:
        if s["name"] == sensor:
            s["detect"] = block
    return rig_from_dict(data, origin="<test rig>")


def test_block_round_trips_and_leaves_other_sensors_alone() -> None:
    rig = _with_block({"max_refinements": 3, "large_max_rms_px": 0.2})
    assert rig_from_dict(rig_to_dict(rig)) == rig
    mono = rig.sensor("mono")
    assert dict(mono.detect) == {"max_refinements": 3, "large_max_rms_px": 0.2}
    assert all(not s.detect for s in rig.sensors if s.name != "mono")
    assert sensor_config(None, rig.sensor("rgb")) is None
    base = DetectConfig(max_candidates=7)
    assert sensor_config(base, rig.sensor("rgb")) is base


def test_plain_number_sets_the_sensors_own_modality() -> None:
    rig = _with_block({"large_max_rms_px": 0.2, "max_refinements": 3})
    base = DetectConfig(max_candidates=7)
    got = sensor_config(base, rig.sensor("mono"))
    default = DetectConfig().large_max_rms_px
    want = dict(default)
    want[Modality.MONO] = 0.2
    assert got == dataclasses.replace(base, max_refinements=3, large_max_rms_px=PerModality(want))
    assert got is not None and got.large_max_rms_px.get(Modality.RGB) == default.get(Modality.RGB)
    # a mapping is taken as in a --detect-config file: it replaces the whole value
    mapped = _with_block({"large_max_rms_px": {"mono": 0.25}})
    got = sensor_config(None, mapped.sensor("mono"))
    assert got is not None and got.large_max_rms_px == PerModality({Modality.MONO: 0.25})


@pytest.mark.parametrize(
    ("block", "message"),
    [
        ({"max_refinments": 3}, "unknown detect option 'max_refinments' (did you mean"),
        ({"max_refinements": 1.5}, "detect option 'max_refinements': expected an integer"),
        ({"large_max_rms_px": {"lidar3d": 1}}, "unknown modality 'lidar3d'"),
    ],
)
def test_bad_block_is_one_line_naming_the_sensor(block: dict[str, Any], message: str) -> None:
    rig = _with_block(block)
    with pytest.raises(DetectError) as err:
        sensor_config(None, rig.sensor("mono"))
    text = str(err.value)
    assert text.startswith("rig sensor 'mono': detect: ") and message in text, text
    assert "\n" not in text


def test_rgbd_plain_number_and_lidar_block_are_refused() -> None:
    rig = _with_block({"large_max_rms_px": 0.2}, sensor="rgbd", name="lab4_rgbd.yaml")
    with pytest.raises(DetectError, match="an rgbd sensor has two streams"):
        sensor_config(None, rig.sensor("rgbd"))
    data = rig_to_dict(load_rig(RIGS / "figure1.yaml"))
    lidar = next(s for s in data["sensors"] if s["modality"] in ("lidar3d", "lidar2d"))
    lidar["detect"] = {"max_refinements": 3}
    with pytest.raises(SchemaError, match=r"detect: expected no detect block for a lidar"):
        rig_from_dict(data, origin="<test rig>")
    data = rig_to_dict(load_rig(RIGS / "lab4.yaml"))
    data["sensors"][1]["detect"] = [1, 2]
    with pytest.raises(SchemaError, match="detect: expected a mapping"):
        rig_from_dict(data, origin="<test rig>")


def test_check_rig_reports_a_bad_block(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rig = _with_block({"min_contarst": 3})
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(rig_to_dict(rig)), encoding="utf-8")
    assert main(["check-rig", str(path)]) == 1
    err = capsys.readouterr().err
    assert "rig sensor 'mono': detect: unknown detect option 'min_contarst'" in err, err
    good = _with_block({"min_contrast": 3})
    path.write_text(yaml.safe_dump(rig_to_dict(good)), encoding="utf-8")
    assert main(["check-rig", str(path)]) == 0


def _balls(path: Path) -> dict[str, list[tuple[int, bytes]]]:
    from ballcal.schemas import open_log

    log = open_log(path)
    rig = log.require_rig()
    out: dict[str, list[tuple[int, bytes]]] = {}
    for s in rig.sensors:
        out[s.name] = [
            (m.log_time_ns, m.message.SerializeToString(deterministic=True))
            for m in log.messages([s.topics.ball])
        ]
    return out


def test_block_applies_to_its_sensor_only_end_to_end(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The same images detected three ways (seeds 1 and 2): plain; with mono's block
    ``large_max_rms_px: X, max_candidates: 3``; with a --detect-config file holding the same
    two values for mono. The block must give the file's mono centres and the plain run's
    other centres, and differ from the plain run on mono (so the block did something)."""
    from ballcal.capture import simulate

    for seed in (1, 2):
        plain_log = tmp_path / f"plain{seed}.mcap"
        block_log = tmp_path / f"block{seed}.mcap"
        simulate(load_rig(RIGS / "lab4.yaml"), plain_log, frames=16, seed=seed)
        rig = _with_block({"large_max_rms_px": 0.05, "max_candidates": 1})
        simulate(rig, block_log, frames=16, seed=seed)
        cfg = tmp_path / "mono.yaml"
        cfg.write_text("large_max_rms_px: {rgb: 0.3, mono: 0.05}\nmax_candidates: 1\n")
        runs: dict[str, dict[str, list[tuple[int, bytes]]]] = {}
        for name, log, extra in (
            ("plain", plain_log, []),
            ("block", block_log, []),
            ("file", plain_log, ["--detect-config", str(cfg)]),
        ):
            out = tmp_path / f"{name}{seed}.centres.mcap"
            args = ["detect", str(log), "-o", str(out), "--quiet", "--json", *extra]
            assert main(args) == 0
            json.loads(capsys.readouterr().out)
            runs[name] = _balls(out)
        assert runs["block"]["mono"] == runs["file"]["mono"]
        assert runs["block"]["mono"] != runs["plain"]["mono"]
        for other in ("rgb", "ir", "depth"):
            assert runs["block"][other] == runs["plain"][other], other
