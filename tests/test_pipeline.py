"""``ballcal run``: stage reuse, outputs, accuracy on a simulated log, bad input."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from ballcal.replay.cli import main
from ballcal.replay.evaluate import evaluate_methods, ground_truth_poses
from ballcal.replay.pipeline import RunOptions, run_pipeline
from ballcal.schemas import LogWriter, Rig, SchemaError, camera_calibration, open_log
from ballcal.schemas.errors import BallcalError


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 90-frame simulated lab4 log (ground truth inside)."""
    from ballcal.capture import simulate
    from ballcal.schemas import load_rig
    from tests.conftest import RIGS

    path = tmp_path_factory.mktemp("pipe") / "lab.mcap"
    simulate(load_rig(RIGS / "lab4.yaml"), path, frames=90, seed=3)
    return path


def _fresh_copy(sim_log: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "lab.mcap"
    shutil.copy2(sim_log, dst)
    return dst


def test_second_run_reuses_and_parameters_rerun_only_what_depends(
    sim_log: Path, tmp_path: Path
) -> None:
    log = _fresh_copy(sim_log, tmp_path)
    first = run_pipeline(log, RunOptions(quiet=True))
    assert [(s.name, s.ran) for s in first.stages] == [("detect", True), ("calibrate", True)]
    for p in (first.centres, first.calib_yaml, first.calib_json, first.report):
        assert p.exists() and p.parent == tmp_path
    assert first.calib_yaml.with_suffix(".mcap").exists()
    centres_mtime = first.centres.stat().st_mtime_ns

    second = run_pipeline(log, RunOptions(quiet=True))
    assert [(s.name, s.ran) for s in second.stages] == [("detect", False), ("calibrate", False)]
    assert first.centres.stat().st_mtime_ns == centres_mtime
    for method, poses in first.estimates.items():
        for sensor, m in poses.items():
            np.testing.assert_allclose(second.estimates[method][sensor], m, atol=1e-9)

    third = run_pipeline(log, RunOptions(quiet=True, method="spw", chauvenet_iterations=1))
    assert [(s.name, s.ran) for s in third.stages] == [("detect", False), ("calibrate", True)]
    assert third.final_method == "spw"

    fourth = run_pipeline(log, RunOptions(quiet=True, detector="hough", method="spw"))
    assert [(s.name, s.ran) for s in fourth.stages] == [("detect", True), ("calibrate", True)]

    forced = run_pipeline(
        log, RunOptions(quiet=True, detector="hough", method="spw", force=frozenset({"calibrate"}))
    )
    assert [(s.name, s.ran) for s in forced.stages] == [("detect", False), ("calibrate", True)]

    report = json.loads(first.report.read_text())
    assert set(report["stages"]) == {"detect", "calibrate"}
    assert report["stages"]["calibrate"]["params"]["method"] == "spw"


def test_calibration_accuracy_against_ground_truth(sim_log: Path, tmp_path: Path) -> None:
    log = _fresh_copy(sim_log, tmp_path)
    result = run_pipeline(log, RunOptions(quiet=True))
    rig = open_log(log).require_rig()
    errors = evaluate_methods(result.estimates, ground_truth_poses(log), rig.reference)
    assert set(errors) == {s.name for s in rig.sensors} - {rig.reference}
    # Bounds about 3-5x the errors measured on this log (mono 1.2 mm, ir 7.7 mm, depth
    # 2.3 mm; IR carries the known ~1 % range bias of its detections): a regression in
    # detection, association or any of the three methods fails here.
    bounds = {"mono": (0.3, 10.0), "ir": (0.5, 30.0), "depth": (0.3, 10.0)}
    for sensor, per in errors.items():
        max_deg, max_mm = bounds[sensor]
        for method in ("spw", "mpw", "mpw-refine"):
            e = per[method]
            assert e.rot_err_deg < max_deg, (sensor, method, e)
            assert e.trans_err_mm < max_mm, (sensor, method, e)


def test_cli_run_prints_a_summary_not_the_whole_file(
    sim_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _fresh_copy(sim_log, tmp_path)
    assert main(["run", str(log)]) == 0
    out = capsys.readouterr().out.splitlines()
    doc = json.loads(log.with_suffix(".calib.json").read_text())
    assert out[0] == f"reference rgb, method {doc['method']}"
    rows = {line.split()[0]: line.split() for line in out[2:5]}
    assert set(rows) == {"mono", "ir", "depth"}
    for s in doc["sensors"]:
        row = rows[s["sensor"]]
        np.testing.assert_allclose([float(v) for v in row[1:4]], s["t_m"], atol=1e-4)
        assert float(row[7]) == pytest.approx(max(s["uncertainty"]["t_sigma_mm"]), abs=0.01)
    assert sum(line.startswith("ros2 run tf2_ros") for line in out) == 3
    assert not any(line.startswith("ballcal_calibration") for line in out)
    assert out[-1].startswith("calibration: ")
    assert main(["run", str(log), "--quiet"]) == 0
    quiet = capsys.readouterr().out.splitlines()
    assert all(line.startswith(("warning:", "calibration: ")) for line in quiet)


def test_cli_run_json_and_rrd(
    sim_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _fresh_copy(sim_log, tmp_path)
    rrd = tmp_path / "run.rrd"
    code = main(["run", str(log), "--json", "--rrd", str(rrd)])
    out = capsys.readouterr().out
    assert code == 0
    doc = json.loads(out)
    assert [s["name"] for s in doc["stages"]] == ["detect", "calibrate"]
    assert all(s["ran"] for s in doc["stages"])
    assert rrd.exists()
    rerun = Path(sys.executable).parent / "rerun"
    proc = subprocess.run([str(rerun), "rrd", "verify", str(rrd)], capture_output=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    # The recording's calibrated transforms are the calibration file's poses.
    from ballcal.replay.calibio import load_calibration_estimates
    from tests.test_review import _entities, _rows

    final = load_calibration_estimates(Path(doc["calibration"]))["final"]
    rig = open_log(log).require_rig()
    entities = _entities(rrd)
    assert {"/rgb/image", "/depth/depth", "/review/log"} <= entities
    for sensor in ("mono", "ir", "depth"):
        row = _rows(rrd, f"/calibration/{sensor}")[0]
        assert row["Transform3D:parent_frame"] == [rig.reference]
        got = np.asarray(row["parent_from_child"], dtype=np.float64).reshape(4, 4)
        np.testing.assert_allclose(got, final[sensor], atol=1e-9, rtol=0)
        assert any(e.startswith(f"/review/errors/{sensor}/") for e in entities)

    code = main(["run", str(log), "--json"])
    doc = json.loads(capsys.readouterr().out)
    assert code == 0 and not any(s["ran"] for s in doc["stages"])


def test_cli_evaluate(sim_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = _fresh_copy(sim_log, tmp_path)
    result = run_pipeline(log, RunOptions(quiet=True))
    assert main(["evaluate", str(result.calib_yaml), str(log), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    names = {s["name"] for s in doc["sensors"]}
    assert names == {"mono", "ir", "depth"}
    for s in doc["sensors"]:
        assert set(s["methods"]) >= {"spw", "mpw", "mpw-refine", "joint", "final"}
        final = s["methods"]["final"]
        assert final == s["methods"]["joint"]  # the default final method


def test_log_without_rig_is_a_one_line_error(
    tmp_path: Path, lab_rig: Rig, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "norig.mcap"
    with LogWriter(log) as w:
        w.write("/rgb/camera_info", camera_calibration(lab_rig.sensor("rgb"), 0), 0)
    assert main(["run", str(log), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "norig.mcap" in err and "carries no rig" in err
    assert not (tmp_path / "norig.centres.mcap").exists()


def test_log_without_images_leaves_no_output(
    tmp_path: Path, lab_rig: Rig, capsys: pytest.CaptureFixture[str]
) -> None:
    log = tmp_path / "empty.mcap"
    with LogWriter(log, lab_rig) as w:
        for s in lab_rig.sensors:
            w.write(s.topics.camera_info, camera_calibration(s, 0), 0)
    assert main(["run", str(log), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert "empty.mcap: missing image topic(s) /rgb/image (rgb)" in err
    leftovers = sorted(p.name for p in tmp_path.iterdir() if p.name != "empty.mcap")
    assert not any(n.endswith((".centres.mcap", ".calib.yaml", ".partial")) for n in leftovers)


def test_centres_log_given_to_run(sim_log: Path, tmp_path: Path) -> None:
    log = _fresh_copy(sim_log, tmp_path)
    result = run_pipeline(log, RunOptions(quiet=True))
    with pytest.raises(BallcalError, match="centres log"):
        run_pipeline(result.centres, RunOptions(quiet=True))


def test_stale_centres_from_another_log_are_not_reused(sim_log: Path, tmp_path: Path) -> None:
    """A LOG.centres.mcap that this run did not produce is recomputed, not trusted."""
    log = _fresh_copy(sim_log, tmp_path)
    other = tmp_path / "other"
    other.mkdir()
    foreign = run_pipeline(_fresh_copy(sim_log, other), RunOptions(quiet=True, detector="hough"))
    shutil.copy2(foreign.centres, tmp_path / "lab.centres.mcap")
    result = run_pipeline(log, RunOptions(quiet=True))
    assert result.stages[0].ran


def test_unknown_force_stage(sim_log: Path, tmp_path: Path) -> None:
    with pytest.raises(BallcalError, match="unknown stage; expected one of detect, calibrate"):
        run_pipeline(sim_log, RunOptions(force=frozenset({"detcet"})))


def test_not_a_log(tmp_path: Path) -> None:
    p = tmp_path / "x.mcap"
    p.write_text("hello")
    with pytest.raises(SchemaError, match="not an MCAP file"):
        run_pipeline(p, RunOptions())


def test_evaluate_uses_the_calibrations_reference_and_reads_mcap(
    sim_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _fresh_copy(sim_log, tmp_path)
    result = run_pipeline(log, RunOptions(quiet=True))
    # The same centres calibrated against mono: the errors must stay small (truth re-expressed).
    cm = tmp_path / "mono_ref.yaml"
    assert (
        main(["calibrate", str(result.centres), "--reference", "mono", "-o", str(cm), "--quiet"])
        == 0
    )
    capsys.readouterr()
    assert main(["evaluate", str(cm), str(log), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["reference"] == "mono"
    assert {s["name"] for s in doc["sensors"]} == {"rgb", "ir", "depth"}
    for s in doc["sensors"]:
        assert s["methods"]["final"]["rot_err_deg"] < 1.5, s
        assert s["methods"]["final"]["trans_err_mm"] < 150.0, s
    # The MCAP calibration log written by `ballcal run` gives the same final poses.
    assert main(["evaluate", str(result.calib_yaml.with_suffix(".mcap")), str(log), "--json"]) == 0
    from_log = json.loads(capsys.readouterr().out)
    assert main(["evaluate", str(result.calib_yaml), str(log), "--json"]) == 0
    from_yaml = json.loads(capsys.readouterr().out)
    final_log = {s["name"]: s["methods"]["final"] for s in from_log["sensors"]}
    final_yaml = {s["name"]: s["methods"]["final"] for s in from_yaml["sensors"]}
    assert final_log.keys() == final_yaml.keys()
    for name, e in final_yaml.items():
        assert final_log[name]["trans_err_mm"] == pytest.approx(e["trans_err_mm"], abs=1e-6)


def test_evaluate_rejects_a_calibration_of_another_rig(
    sim_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    other = tmp_path / "other.yaml"
    other.write_text(
        "reference: s0\nsensors:\n  - sensor: s1\n    parent_from_child: "
        "[[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]\n"
    )
    assert main(["evaluate", str(other), str(sim_log)]) == 1
    err = capsys.readouterr().err
    assert "reference sensor 's0' is not a sensor of" in err


def test_outputs_never_overwrite_inputs(
    sim_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _fresh_copy(sim_log, tmp_path)
    before = log.read_bytes()
    assert main(["run", str(log), "--rrd", str(log), "--quiet"]) == 1
    assert "that is an input of this command" in capsys.readouterr().err
    assert main(["recover", str(log), "-o", str(log)]) == 1
    assert main(["replay", str(log), "--rrd", str(log)]) == 1
    assert main(["detect", str(log), "--rrd", str(log), "--quiet"]) == 1
    assert log.read_bytes() == before


def test_radius_is_part_of_the_detect_stage_key(tmp_path: Path) -> None:
    from ballcal.capture import simulate
    from ballcal.schemas import load_rig
    from tests.conftest import RIGS

    log = tmp_path / "small.mcap"
    rig = load_rig(RIGS / "lab4.yaml")
    simulate(rig, log, frames=24, seed=1)
    ran = lambda r: [(s.name, s.ran) for s in r.stages]  # noqa: E731
    first = run_pipeline(log, RunOptions(quiet=True, detector="hough"))
    assert ran(first) == [("detect", True), ("calibrate", True)]
    bigger = RunOptions(quiet=True, detector="hough", radius_m=1.1 * rig.ball.radius_m)
    second = run_pipeline(log, bigger)
    assert ran(second) == [("detect", True), ("calibrate", True)]
    centres = open_log(second.centres)
    assert centres.rig is not None and centres.rig.ball.radius_m == bigger.radius_m
    assert centres.metadata["ballcal.log"]["ball_radius_source"] == "override"
    report = json.loads(second.report.read_text())
    assert report["stages"]["detect"]["params"]["radius_m"] == bigger.radius_m
    assert ran(run_pipeline(log, bigger)) == [("detect", False), ("calibrate", False)]
    back = run_pipeline(log, RunOptions(quiet=True, detector="hough"))
    assert ran(back) == [("detect", True), ("calibrate", True)]
    assert open_log(back.centres).metadata["ballcal.log"]["ball_radius_source"] == "rig"


def test_cli_run_bad_radius_is_a_one_line_error(
    sim_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = main(["run", str(sim_log), "-o", str(tmp_path), "--radius", "0.0001", "--quiet"])
    assert code == 1
    err = capsys.readouterr().err
    assert err == (
        "ballcal run: error: --radius 0.0001: expected a ball radius in metres "
        "between 0.005 and 1\n"
    )
    assert not list(tmp_path.iterdir())


def test_truncated_capture_log_warns_in_the_calibration(sim_log: Path, tmp_path: Path) -> None:
    """A capture log cut at 60 % calibrates from what was recovered, and the calibration
    files (not just the detect stage's console line) say so, with the amount lost."""
    cut = tmp_path / "cut.mcap"
    data = sim_log.read_bytes()
    cut.write_bytes(data[: int(len(data) * 0.6)])
    result = run_pipeline(cut, RunOptions(quiet=True, method="mpw-refine"))
    assert result.calibration is not None
    lines = [w for w in result.calibration.warnings if "truncated capture log" in w]
    assert len(lines) == 1 and "recovered" in lines[0] and "bytes" in lines[0]
    doc = json.loads(cut.with_suffix(".calib.json").read_text())
    assert any("truncated capture log" in w for w in doc["warnings"])
    # the complete log's calibration carries no such warning
    whole = run_pipeline(_fresh_copy(sim_log, tmp_path), RunOptions(quiet=True, method="spw"))
    assert whole.calibration is not None
    assert not any("truncated" in w for w in whole.calibration.warnings)


def test_run_json_and_run_report_carry_the_numbers(
    sim_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`run --json` (and LOG.run.json's summary) name every rig sensor with its status,
    pose and 1σ as in the calibration file, and its frames detected and rejected as the
    centres log holds them."""
    log = _fresh_copy(sim_log, tmp_path)
    assert main(["run", str(log), "-q", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    rig = open_log(log).require_rig()
    assert [s["sensor"] for s in out["sensors"]] == rig.sensor_names
    calib = json.loads(log.with_suffix(".calib.json").read_text())
    by_name = {s["sensor"]: s for s in calib["sensors"]}
    centres = open_log(log.with_suffix(".centres.mcap"))
    for row in out["sensors"]:
        name = row["sensor"]
        topic = rig.sensor(name).topics.ball
        msgs = [m.message for m in centres.messages(topics=[topic])]
        assert row["frames"] == len(msgs)
        assert row["detected"] == sum(1 for m in msgs if m.detected)
        assert row["rejected"] == row["frames"] - row["detected"]
        if name == rig.reference:
            assert row["status"] == "reference"
            continue
        assert row["status"] == "calibrated"
        assert row["t_m"] == by_name[name]["t_m"] and row["rpy_deg"] == by_name[name]["rpy_deg"]
        assert row["t_sigma_mm"] == by_name[name]["uncertainty"]["t_sigma_mm"]
    assert out["warnings"] == calib["warnings"]
    report = json.loads(log.with_suffix(".run.json").read_text())
    assert report["summary"]["sensors"] == out["sensors"]


def _rounded(value: object, digits: int = 9) -> object:
    """Floats to ``digits`` significant digits, recursively."""
    if isinstance(value, float):
        return float(f"{value:.{digits}g}")
    if isinstance(value, list | tuple):
        return [_rounded(v, digits) for v in value]
    return value


def _review_content(rrd: Path) -> dict[str, list[list[tuple[str, object]]]]:
    """Entity -> rows (each row: (column, value) pairs, every column but rerun's row id),
    sorted by their values to 6 significant digits, of the review's derived data: poses,
    3D centres, outliers, confidence, e_i series, decisions, summary."""
    from rerun.chunk import RrdReader

    prefixes = ("/review/", "/calibration/", "/centres_3d/", "/confidence/", "/ground_truth/")
    out: dict[str, list[list[tuple[str, object]]]] = {}
    for ch in RrdReader(str(rrd)).stream():
        if not ch.entity_path.startswith(prefixes):
            continue
        batch = ch.to_record_batch()
        keep = [n for n in batch.schema.names if "RowId" not in n]
        cols = []
        for n in keep:
            col = batch.column(n)
            if pa.types.is_timestamp(col.type):  # nanoseconds as int
                col = col.cast(pa.int64())
            cols.append(col.to_pylist())
        rows = out.setdefault(ch.entity_path, [])
        rows += [sorted(zip(keep, r, strict=True)) for r in zip(*cols, strict=True)]
    return {e: sorted(v, key=lambda row: repr(_rounded(row, 6))) for e, v in out.items()}


def _same_values(a: object, b: object) -> bool:
    """Equal structures, floats within 1e-6 relative or 1e-9 absolute: a reused stage's
    poses are read back from the calibration file, which holds 12 significant digits, and
    the recording holds float32, so the two runs' values may be adjacent float32s (a
    comparison by rounding would flip at digit boundaries, and near zero)."""
    if isinstance(a, float) or isinstance(b, float):
        if not (isinstance(a, int | float) and isinstance(b, int | float)):
            return False
        return math.isclose(float(a), float(b), rel_tol=1e-6, abs_tol=1e-9)
    if isinstance(a, list | tuple) and isinstance(b, list | tuple):
        return len(a) == len(b) and all(_same_values(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def test_run_rrd_with_a_reused_calibration_still_reviews_errors(
    sim_log: Path, tmp_path: Path
) -> None:
    """A second `run --rrd` reuses both stages; its recording still carries the per-point
    errors, removed points, decisions and warnings (the calibration is recomputed for the
    review and checked against the stored one): the same review, value for value, as the
    first run's."""
    log = _fresh_copy(sim_log, tmp_path)
    seen = []
    for name in ("first.rrd", "second.rrd"):
        rrd = tmp_path / name
        assert main(["run", str(log), "-q", "--rrd", str(rrd)]) == 0
        seen.append(_review_content(rrd))
    report = json.loads(log.with_suffix(".run.json").read_text())
    assert "calibrate" in report["stages"]
    assert any(e.startswith("/review/errors/") for e in seen[0])
    assert {"/review/log", "/review/summary"} <= set(seen[0])
    assert set(seen[1]) == set(seen[0])
    differ = [e for e in seen[0] if not _same_values(seen[1][e], seen[0][e])]
    assert not differ, differ


def test_run_rrd_refuses_a_reused_calibration_its_centres_no_longer_give(
    sim_log: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    """The review of a reused calibration recomputes it; a result that differs from the
    stored one (here: moved by 1 µm) is one clear line and no recording, not a review of
    other numbers than the file's."""
    from ballcal.replay import pipeline

    log = _fresh_copy(sim_log, tmp_path)
    assert main(["run", str(log), "-q"]) == 0
    original = pipeline.calibrate_centres

    def moved(*args: object, **kwargs: object) -> object:
        calib = original(*args, **kwargs)
        s = next(iter(calib.sensors.values()))
        s.ref_from_sensor[s.method][0, 3] += 1e-6
        return calib

    monkeypatch.setattr(pipeline, "calibrate_centres", moved)
    capsys.readouterr()
    rrd = tmp_path / "x.rrd"
    assert main(["run", str(log), "-q", "--rrd", str(rrd)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert [line.split()[:2] for line in err[:-1]] == [
        ["detect", "reused"],
        ["calibrate", "reused"],
    ]
    assert "differs" in err[-1] and "--force calibrate" in err[-1]
    assert not rrd.exists() and not list(tmp_path.glob("x.rrd*"))
