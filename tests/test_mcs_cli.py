"""``ballcal mcs``: outputs (JSON, CSV, PNG, RRD), pose files, rigs and bad input."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from ballcal.replay.cli import EXIT_ERROR, EXIT_OK, main

FAST = ["--samples", "300", "--sigmas", "0.05,0.1"]


def test_outputs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out_json, out_csv = tmp_path / "m.json", tmp_path / "m.csv"
    png, rrd = tmp_path / "g.png", tmp_path / "g.rrd"
    args = ["mcs", *FAST, "--json", str(out_json), "--csv", str(out_csv)]
    code = main([*args, "--png", str(png), "--rrd", str(rrd)])
    assert code == EXIT_OK
    text = capsys.readouterr().out
    assert "Table 2" in text and "Table 3" in text and "Table 4" in text
    rows = json.loads(out_json.read_text())
    assert [r["sigma_rad"] for r in rows] == [0.05, 0.1]
    row = rows[1]
    assert row["pdf"] == "gaussian" and row["sigma_m"] == 0.1
    assert row["paths"] == [[0, 1], [0, 2, 1], [0, 3, 1], [0, 2, 3, 1], [0, 3, 2, 1]]
    for var in ("phi", "theta", "psi", "tx", "ty", "tz"):
        v = row[var]
        assert len(v["mean"]) == 5 and len(v["std"]) == 5
        # σ_M recomputed from the per-path std it reports (eq. 22) and G from σ_M (eq. 23)
        sm = math.sqrt(sum(s * s for s in v["std"])) / 5
        assert v["sigma_m"] == pytest.approx(sm, rel=1e-12)
        assert v["gain_pct"] == pytest.approx(100 * (1 - sm / 0.1), rel=1e-9)
        assert set(v["gain_measured_pct"]) == {"svd", "euler"}
    assert row["phi"]["truth"] == pytest.approx(math.radians(35))
    with out_csv.open() as f:
        lines = list(csv.DictReader(f))
    assert len(lines) == 2 * 6
    assert float(lines[6 + 4]["sigma_M_eq22"]) == pytest.approx(row["ty"]["sigma_m"])

    import cv2

    img = cv2.imread(str(png))
    assert img is not None and img.shape == (600, 960, 3)
    # the two curves are drawn in their colours (BGR): phi blue-ish, t_y red
    assert np.any(np.all(img == (180, 90, 20), axis=-1))
    assert np.any(np.all(img == (30, 30, 200), axis=-1))

    from rerun.chunk import RrdReader

    paths = {str(p) for p in RrdReader(str(rrd)).store().schema().entity_paths()}
    assert "/mcs/gain/eq22/phi" in paths and "/mcs/gain/svd/ty" in paths
    assert "/mcs/figure7" in paths


def test_pose_file_csv_yaml_and_rig(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    csv_file = tmp_path / "p.csv"
    csv_file.write_text(
        "name,x_m,y_m,z_m,phi_deg,theta_deg,psi_deg\n"
        "left,-0.05,-1,0.25,35,0,0\nright,-0.05,1,0.25,-35,0,0\ntop,-0.02,0,0.05,0,0,0\n"
    )
    js = tmp_path / "a.json"
    assert (
        main(["mcs", *FAST, "--poses", str(csv_file), "--target", "left", "--json", str(js)]) == 0
    )
    from_csv = json.loads(js.read_text())
    assert main(["mcs", *FAST, "--json", str(js)]) == 0
    default = json.loads(js.read_text())
    assert from_csv[1]["phi"]["std"] == default[1]["phi"]["std"]  # same poses, same seed
    yaml_file = tmp_path / "p.yaml"
    yaml_file.write_text(
        "sensors:\n"
        "  - {x_m: 0, y_m: 1, z_m: 0, yaw_deg: 90, pitch_deg: 0, roll_deg: 0}\n"
        "  - {x_m: 1, y_m: 0, z_m: 0, yaw_deg: 0, pitch_deg: 0, roll_deg: 10}\n"
    )
    assert main(["mcs", *FAST, "--poses", str(yaml_file), "--target", "2", "--json", str(js)]) == 0
    rows = json.loads(js.read_text())
    assert rows[0]["psi"]["truth"] == pytest.approx(math.radians(10))  # roll = ψ, about x
    assert rows[0]["paths"] == [[0, 2], [0, 1, 2]]
    rig = Path(__file__).resolve().parents[1] / "rigs" / "atlascar2.yaml"
    assert main(["mcs", *FAST, "--rig", str(rig), "--target", "s3", "--max-length", "2"]) == 0
    assert "s0 s1 s3" in capsys.readouterr().out


def test_rig_without_pose_is_an_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rig = Path(__file__).resolve().parents[1] / "rigs" / "atlascar2.yaml"
    pose_of_s2 = "ref_from_sensor: {t_m: [-1.0, -0.25, -0.05], rpy_deg: [0.0, 35.0, 0.0]}"
    text = "".join(
        line for line in rig.read_text().splitlines(keepends=True) if pose_of_s2 not in line
    )
    assert text != rig.read_text()
    bad = tmp_path / "rig.yaml"
    bad.write_text(text)
    assert main(["mcs", *FAST, "--rig", str(bad)]) == EXIT_ERROR
    assert "sensor 's2' has no ref_from_sensor" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("content", "extra", "message"),
    [
        ("x_m,y_m,z_m,phi_deg,theta_deg\n0,0,0,0,0\n1,1,1,0,0\n", [], "missing field psi_deg"),
        ("x_m,z_m,phi_deg,theta_deg,psi_deg\n0,0,0,0,0\n1,1,0,0,0\n", [], "missing field y_m"),
        ("x_m,y_m,z_m,phi_deg,theta_deg,psi_deg\n0,0,0,0,0,0\n", [], "at least 2 non-reference"),
        ("x_m,y_m,z_m,phi_deg,theta_deg,psi_deg\n0,0,0,0,0,0\n1,abc,0,0,0,0\n", [], "y_m"),
        (None, ["--sigmas", "0.1,-0.2"], "sigma_rad must be a positive"),
        (None, ["--target", "0"], "is the reference sensor"),
        (None, ["--target", "F0"], "is the reference sensor"),
        (None, ["--target", "9"], "expected a sensor index in 1..3"),
        (None, ["--paths", "bogus"], "unknown path strategy"),
    ],
)
def test_bad_input(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    content: str | None,
    extra: list[str],
    message: str,
) -> None:
    args = ["mcs", "--samples", "10", "--sigmas", "0.1", *extra]
    if content is not None:
        f = tmp_path / "bad.csv"
        f.write_text(content)
        args += ["--poses", str(f)]
    assert main(args) == EXIT_ERROR
    err = capsys.readouterr().err
    assert err.startswith("ballcal mcs: error:") and message in err
    assert err.count("\n") == 1


@pytest.mark.parametrize(
    ("header", "row", "fragment"),
    [
        (
            "name,x_m,y_m,z_m,phi_deg,theta_deg,psi_deg,roll_deg",
            "a,0,0,0,0,0,0,50",
            "one angle set",
        ),
        (
            "name,x_m,y_m,z_m,phi_deg,theta_deg,psi_deg,extra",
            "a,0,0,0,0,0,0,1",
            "unknown field(s) extra",
        ),
    ],
)
def test_pose_file_ambiguity_is_an_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], header: str, row: str, fragment: str
) -> None:
    p = tmp_path / "poses.csv"
    rows = [header, row, row.replace("a,", "b,", 1)]
    p.write_text("\n".join(rows) + "\n")
    assert main(["mcs", "--poses", str(p), "--samples", "100"]) == EXIT_ERROR
    err = capsys.readouterr().err
    assert "poses.csv" in err and fragment in err
