"""``ballcal demo`` never shows a wrong pose as if it were right: on a recording too short
for the ball to cover the volume, every sensor whose final pose is off by more than the
reliability limits is marked UNRELIABLE in the table and listed (with its reason) in the
JSON, and the calibration's warnings are printed (simulator ground truth, several seeds)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ballcal.replay.cli import main


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_short_demo_marks_every_wrong_pose(seed: int, capsys: pytest.CaptureFixture[str]) -> None:
    args = ["demo", "--frames", "30", "--seed", str(seed), "--no-rrd", "-q"]
    assert main([*args, "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    final = doc["final_method"]
    assert doc["warnings"]
    for entry in doc["sensors"]:
        name, err = entry["name"], entry["methods"][final]
        if err["rot_err_deg"] > 0.5 or err["trans_err_mm"] > 20.0:
            assert name in doc["unreliable"], (name, err)
            assert doc["unreliable"][name]
    assert main(args) == 0
    table = capsys.readouterr().out
    for name in doc["unreliable"]:
        row = next(line for line in table.splitlines() if line.startswith(f"{name} "))
        assert row.endswith("UNRELIABLE")
    assert "calibration warnings" in table


def test_evaluate_marks_what_the_calibration_marks(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "short.mcap"
    assert main(["simulate", "lab4", "--frames", "30", "-o", str(log), "-q"]) == 0
    assert main(["run", str(log), "-q"]) == 0
    calib = json.loads(log.with_name("short.calib.json").read_text())
    marked = {s["sensor"] for s in calib["sensors"] if s["status"] == "unreliable"}
    assert marked  # 1 s of motion: not every pose is determined
    capsys.readouterr()
    assert main(["evaluate", str(log.with_name("short.calib.yaml")), str(log), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc["unreliable"]) == marked
