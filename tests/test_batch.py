"""``ballcal batch``: many logs on a local process pool and on a real local Ray (2 CPUs).

The truth for every log is a sequential ``ballcal run`` of it: each engine must give the
same centres logs, byte for byte, and the same calibration; so must a long log detected in
time shards on several workers. Bad logs (truncated, no rig, not MCAP) fail with one line
while the others succeed; a worker that dies mid-log (``BALLCAL_BATCH_FAULT``) loses no
finished result and the batch completes, or completes on ``--retry-failed``.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any, Literal

import pytest

from ballcal import capture
from ballcal.detect import DetectError
from ballcal.detect.shards import (
    AUTO_MIN_SHARD_IMAGES,
    auto_shard_ns,
    detect_shard,
    indexed_stamps,
    merge_shards,
    plan_shards,
)
from ballcal.replay.batch import (
    FAULT_ENV,
    RESULT_FILE,
    RUNS_DIR,
    WORKER_DIED,
    BatchItem,
    collect_items,
    copy_log_with_rig,
    make_item,
    process_item,
    process_shard,
    run_batch,
)
from ballcal.replay.cli import main
from ballcal.replay.errors import ReplayError
from ballcal.replay.pipeline import RunOptions
from ballcal.schemas import load_rig, open_log
from tests.conftest import RIGS, centres_log_content

FRAMES = 20
GOOD = 3


def _simulate(path: Path, seed: int, rig: Path = RIGS / "lab4.yaml", **kw: Any) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    capture.simulate(load_rig(rig), path, frames=kw.pop("frames", FRAMES), seed=seed, **kw)
    return path


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Three good logs, a truncated one and one without a rig, in one folder."""
    d = tmp_path_factory.mktemp("batch_logs")
    out = {f"good{i}": _simulate(d / f"good{i}.mcap", seed=10 + i) for i in range(GOOD)}
    data = out["good0"].read_bytes()
    (d / "truncated.mcap").write_bytes(data[: len(data) // 25])
    out["truncated"] = d / "truncated.mcap"
    copy_log_with_rig(out["good1"], d / "norig.mcap", None)
    out["norig"] = d / "norig.mcap"
    return out


def _poses(record: dict[str, Any]) -> dict[str, Any]:
    return {s["sensor"]: (s["parent_from_child"], s["uncertainty"]) for s in record["sensors"]}


@pytest.fixture(scope="module")
def sequential(logs: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``ballcal run`` of each good log, one after the other."""
    out = tmp_path_factory.mktemp("batch_seq")
    for i in range(GOOD):
        assert main(["run", str(logs[f"good{i}"]), "-o", str(out), "--quiet"]) == 0
    return out


@pytest.fixture(scope="module")
def batches(
    logs: dict[str, Path], tmp_path_factory: pytest.TempPathFactory
) -> dict[str, list[dict[str, Any]]]:
    """The folder of logs through ``ballcal batch`` on both engines, 2 workers each."""
    folder = logs["good0"].parent
    out: dict[str, list[dict[str, Any]]] = {}
    for engine in ("local", "ray"):
        d = tmp_path_factory.mktemp(f"batch_{engine}")
        code = main(
            ["batch", str(folder), "-o", str(d), "--engine", engine, "--workers", "2", "--quiet"]
        )
        assert code == 1  # two logs failed
        out[engine] = json.loads((d / "results.json").read_text())
        out[f"{engine}_dir"] = d  # type: ignore[assignment]
    return out


def test_engines_match_sequential_runs(
    logs: dict[str, Path], sequential: Path, batches: dict[str, Any]
) -> None:
    for engine in ("local", "ray"):
        by_log = {r["log"]: r for r in batches[engine]}
        for i in range(GOOD):
            log = logs[f"good{i}"]
            rec = by_log[str(log)]
            assert rec["status"] == "ok" and rec["error"] is None
            centres = Path(rec["outputs"]["centres"])
            assert centres.parent == batches[f"{engine}_dir"] / RUNS_DIR / rec["id"]
            truth = sequential / f"good{i}.centres.mcap"
            assert centres_log_content(centres) == centres_log_content(truth)
            assert centres.read_bytes() == truth.read_bytes()
            seq_doc = json.loads((sequential / f"good{i}.calib.json").read_text())
            assert _poses(rec) == {
                s["sensor"]: (s["parent_from_child"], s.get("uncertainty"))
                for s in seq_doc["sensors"]
            }
    # the same records, but for the output folder named in paths
    local, ray = (
        json.loads(json.dumps(batches[e]).replace(str(batches[f"{e}_dir"]), "OUT"))
        for e in ("local", "ray")
    )
    assert local == ray


def test_bad_logs_fail_with_one_line_and_the_rest_succeed(
    logs: dict[str, Path], batches: dict[str, Any]
) -> None:
    for engine in ("local", "ray"):
        by_log = {Path(r["log"]).name: r for r in batches[engine]}
        assert sorted(by_log) == sorted(p.name for p in logs.values())  # input order: sorted
        assert [Path(r["log"]).name for r in batches[engine]] == sorted(by_log)
        assert {n for n, r in by_log.items() if r["status"] == "ok"} == {
            f"good{i}.mcap" for i in range(GOOD)
        }
        for name in ("truncated.mcap", "norig.mcap"):
            rec = by_log[name]
            assert rec["status"] == "failed" and rec["sensors"] == []
            assert rec["error"] and "\n" not in rec["error"]
        assert "carries no rig" in by_log["norig.mcap"]["error"]
        # the truncated log was salvaged (a warning says so) but holds too little to calibrate
        assert any("truncated" in w for w in by_log["truncated.mcap"]["warnings"])


def test_results_hold_every_sensor_with_pose_uncertainty_detections(
    logs: dict[str, Path], batches: dict[str, Any]
) -> None:
    rig = load_rig(RIGS / "lab4.yaml")
    for rec in batches["local"]:
        if rec["status"] != "ok":
            continue
        assert rec["reference"] == rig.reference
        names = {s["sensor"] for s in rec["sensors"]}
        assert names == set(rig.sensor_names) - {rig.reference}
        summary = json.loads(
            open_log(rec["outputs"]["centres"]).metadata["ballcal.detect"]["summary_json"]
        )
        for s in rec["sensors"]:
            assert len(s["t_m"]) == 3 and len(s["rpy_deg"]) == 3 and len(s["quat_xyzw"]) == 4
            assert len(s["uncertainty"]["covariance_6x6"]) == 6
            assert s["detections"]["frames"] == summary["sensors"][s["sensor"]]["frames"]
            assert s["detections"]["detections"] == summary["sensors"][s["sensor"]]["detections"]
            assert all(s["sensor"] in w.split(":")[0].split("/") for w in s["warnings"])
    rows = list(csv.DictReader((batches["local_dir"] / "results.csv").open()))
    n_rows = sum(max(len(r["sensors"]), 1) for r in batches["local"])
    assert len(rows) == n_rows
    first = next(r for r in batches["local"] if r["status"] == "ok")
    row = next(r for r in rows if r["log"] == first["log"])
    s0 = first["sensors"][0]
    assert row["sensor"] == s0["sensor"] and float(row["x_m"]) == s0["t_m"][0]
    assert float(row["t_sigma_x_mm"]) == s0["uncertainty"]["t_sigma_mm"][0]


def test_rerun_reuses_every_stage_and_retry_runs_only_the_failed(
    logs: dict[str, Path], tmp_path: Path
) -> None:
    folder = tmp_path / "in"
    folder.mkdir()
    for name in ("good0", "norig"):
        shutil.copy(logs[name], folder / f"{name}.mcap")
    out = tmp_path / "out"
    opts = RunOptions()
    first = run_batch(collect_items([folder]), opts, out, quiet=True)
    assert [r["status"] for r in first.results] == ["ok", "failed"]
    assert first.results[0]["stages"] == {"detect": "ran", "calibrate": "ran"}
    again = run_batch(collect_items([folder]), opts, out, quiet=True)
    assert again.results[0]["stages"] == {"detect": "reused", "calibrate": "reused"}
    ok_file = out / RUNS_DIR / first.results[0]["id"] / RESULT_FILE
    before = ok_file.stat().st_mtime_ns
    # the rig-less log is fixed in place; --retry-failed runs it alone
    copy_log_with_rig(logs["good1"], folder / "norig.mcap", load_rig(RIGS / "lab4.yaml"))
    retry = run_batch(None, opts, out, retry_failed=True, quiet=True)
    assert retry.processed == 1
    assert [r["status"] for r in retry.results] == ["ok", "ok"]
    assert retry.results[1]["stages"] == {"detect": "ran", "calibrate": "ran"}
    assert ok_file.stat().st_mtime_ns == before
    assert json.loads((out / "results.json").read_text()) == retry.results


def test_manifest_rig_override_and_tags(logs: dict[str, Path], tmp_path: Path) -> None:
    shutil.copy(logs["norig"], tmp_path / "norig.mcap")
    shutil.copy(RIGS / "lab4.yaml", tmp_path / "lab4.yaml")
    manifest = tmp_path / "fleet.csv"
    manifest.write_text(
        f"log,rig,vehicle,date\nnorig.mcap,lab4.yaml,van7,2026-03-01\n{logs['good2']},,van8,\n"
    )
    yaml_manifest = tmp_path / "fleet.yaml"
    yaml_manifest.write_text(
        "logs:\n  - {log: norig.mcap, rig: lab4.yaml, tags: {vehicle: van7, date: 2026-03-01}}\n"
        f"  - {{log: {logs['good2']}, vehicle: van8}}\n"
    )
    assert collect_items([yaml_manifest]) == collect_items([manifest])
    out = tmp_path / "out"
    assert main(["batch", str(manifest), "-o", str(out), "--quiet"]) == 0
    results = json.loads((out / "results.json").read_text())
    assert [r["tags"] for r in results] == [
        {"vehicle": "van7", "date": "2026-03-01"},
        {"vehicle": "van8"},
    ]
    assert results[0]["rig"] == str(tmp_path / "lab4.yaml")
    assert all(r["status"] == "ok" for r in results)
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert {r["tag.vehicle"] for r in rows} == {"van7", "van8"}
    # the override's copy is made once: a re-run reuses it and every stage
    again = run_batch(collect_items([manifest]), RunOptions(), out, quiet=True)
    assert again.results[0]["stages"] == {"detect": "reused", "calibrate": "reused"}


def test_collect_items_skips_outputs_and_reports_missing(
    tmp_path: Path, logs: dict[str, Path]
) -> None:
    shutil.copy(logs["good0"], tmp_path / "a.mcap")
    assert main(["run", str(tmp_path / "a.mcap"), "--quiet"]) == 0  # outputs beside it
    items = collect_items([tmp_path, tmp_path / "missing.mcap", tmp_path / "a.mcap"])
    assert [i.log.name for i in items] == ["a.mcap", "missing.mcap"]
    assert items[0] == make_item(tmp_path / "a.mcap")
    assert BatchItem.from_json(items[0].to_json(), "x") == items[0]
    (tmp_path / "empty").mkdir()
    with pytest.raises(ReplayError, match="no capture logs"):
        collect_items([tmp_path / "empty"])
    (tmp_path / "m.csv").write_text("path\nx.mcap\n")
    with pytest.raises(ReplayError, match="'log' column"):
        collect_items([tmp_path / "m.csv"])


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["batch"], "give INPUT"),
        (["batch", "x.mcap", "--address", "auto"], "--address needs --engine ray"),
        (["batch", "--retry-failed", "-o", "nowhere"], "no previous batch"),
        (["batch", "x.mcap", "--retry-failed"], "no INPUT"),
    ],
)
def test_cli_errors_are_one_line(
    argv: list[str],
    message: str,
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and message in err


def _batch_cli(argv: list[str], fault: str | None = None) -> subprocess.CompletedProcess[str]:
    """``ballcal batch ARGV`` in a fresh process (its pool workers and Ray see ``fault``
    as ``BALLCAL_BATCH_FAULT``)."""
    env = {k: v for k, v in os.environ.items() if k != FAULT_ENV}
    if fault is not None:
        env[FAULT_ENV] = fault
    return subprocess.run(
        [sys.executable, "-m", "ballcal.replay", "batch", *argv, "--quiet"],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )


def _died(out: Path) -> list[Path]:
    """The marker files of the workers that the fault hook made exit."""
    return sorted(out.glob(f"{RUNS_DIR}/*/fault-died-*"))


@pytest.mark.parametrize("engine", ["local", "ray"])
def test_worker_dying_mid_log_loses_no_finished_result(
    logs: dict[str, Path], tmp_path: Path, engine: str
) -> None:
    folder = tmp_path / "in"
    folder.mkdir()
    for i in range(4):
        shutil.copy(logs[f"good{i % GOOD}"], folder / f"log{i}.mcap")
    out = tmp_path / "out"
    # the worker detecting log3 exits after its first frame batch; log3 starts only once
    # log0 or log1 (the first two, one per worker) has finished
    argv = [str(folder), "-o", str(out), "--workers", "2", "--engine", engine]
    run = _batch_cli(argv, fault="log3.mcap:1")
    assert run.returncode == 0, run.stderr
    [marker] = _died(out)
    assert marker.parent.name.startswith("log3-")
    died_ns = marker.stat().st_mtime_ns
    results = json.loads((out / "results.json").read_text())
    assert [Path(r["log"]).name for r in results] == [f"log{i}.mcap" for i in range(4)]
    assert all(r["status"] == "ok" for r in results)
    # a log finished before the death kept its result: not run again afterwards
    before = [
        r for r in results if (out / RUNS_DIR / r["id"] / RESULT_FILE).stat().st_mtime_ns < died_ns
    ]
    assert before and all(r["stages"] == {"detect": "ran", "calibrate": "ran"} for r in before)
    # the dead worker's log was run again (on the remaining or a new worker) to the same result
    by_name = {Path(r["log"]).name: r for r in results}
    assert by_name["log3.mcap"]["sensors"] == by_name["log0.mcap"]["sensors"]


def test_log_whose_worker_died_twice_completes_on_retry_failed(
    logs: dict[str, Path], tmp_path: Path
) -> None:
    folder = tmp_path / "in"
    folder.mkdir()
    for i in range(3):
        shutil.copy(logs[f"good{i}"], folder / f"log{i}.mcap")
    out = tmp_path / "out"
    # log1's worker dies three times: with log0 or log2 in flight twice (the pool cannot
    # tell whose worker died, so both get another try), then run alone
    run = _batch_cli([str(folder), "-o", str(out), "--workers", "2"], fault="log1.mcap:3")
    assert run.returncode == 1
    assert len(_died(out)) == 3
    results = json.loads((out / "results.json").read_text())
    assert [r["status"] for r in results] == ["ok", "failed", "ok"]
    assert results[1]["error"] == WORKER_DIED
    kept = {r["id"]: (out / RUNS_DIR / r["id"] / RESULT_FILE).read_bytes() for r in results}
    retry = _batch_cli(["--retry-failed", "-o", str(out), "--workers", "2"])
    assert retry.returncode == 0, retry.stderr
    again = json.loads((out / "results.json").read_text())
    assert [r["status"] for r in again] == ["ok", "ok", "ok"]
    for r in (again[0], again[2]):
        assert (out / RUNS_DIR / r["id"] / RESULT_FILE).read_bytes() == kept[r["id"]]


LONG_FRAMES = 70  # 2.3 s of lab4 at 30 fps: 3 batches per camera
SHARD_S = 0.8


@pytest.fixture(scope="module")
def long_log(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A long log and its centres log from one ``ballcal run`` (the truth)."""
    d = tmp_path_factory.mktemp("batch_long")
    log = _simulate(d / "in" / "long.mcap", seed=7, frames=LONG_FRAMES)
    assert main(["run", str(log), "-o", str(d / "seq"), "--quiet"]) == 0
    return {"log": log, "centres": d / "seq" / "long.centres.mcap", "calib": d / "seq"}


def test_shards_merge_into_the_single_run_bit_for_bit(
    long_log: dict[str, Path], tmp_path: Path
) -> None:
    truth = long_log["centres"].read_bytes()
    rig = open_log(long_log["log"]).require_rig()
    cams = [s.name for s in rig.sensors if s.modality.is_camera]
    meta = open_log(long_log["centres"]).metadata["ballcal.log"]
    prov = {k: meta[k] for k in ("stage", "stage_key", "input_sha256")}
    counts = {n: 0 for n in cams}
    for shard_s in (0.8, 0.35, 10.0):
        shards = plan_shards(long_log["log"], shard_s)
        batches = [b for s in shards for b in s.batches]
        # every frame of every camera in exactly one batch of 32 (the last one shorter)
        for name in cams:
            mine = sorted((b.first_index, b.frames) for b in batches if b.sensor == name)
            assert [f for f, _ in mine] == list(range(0, 32 * len(mine), 32))
            counts[name] = sum(n for _, n in mine)
        assert counts == {
            n: open_log(long_log["log"]).topics()[rig.sensor(n).topics.image].message_count
            for n in cams
        }
        assert (len(shards) == 1) == (shard_s == 10.0)
        results = [detect_shard(long_log["log"], s) for s in reversed(shards)]
        out = tmp_path / f"merged-{shard_s}.centres.mcap"
        merge_shards(long_log["log"], out, results, provenance=prov)
        assert centres_log_content(out) == centres_log_content(long_log["centres"])
        assert out.read_bytes() == truth
    # a missing shard is an error, never a centres log with a hole
    shards = plan_shards(long_log["log"], SHARD_S)
    partial = [detect_shard(long_log["log"], s) for s in shards[1:]]
    with pytest.raises(DetectError, match="no shard detected this batch"):
        merge_shards(long_log["log"], tmp_path / "hole.centres.mcap", partial, provenance=prov)
    assert not (tmp_path / "hole.centres.mcap").exists()


@pytest.mark.parametrize("engine", ["local", "ray"])
def test_long_log_in_shards_on_both_engines_with_a_dying_worker(
    long_log: dict[str, Path], logs: dict[str, Path], tmp_path: Path, engine: str
) -> None:
    out = tmp_path / "out"
    short = logs["good0"]  # 0.7 s: one task
    argv = [str(long_log["log"]), str(short), "-o", str(out), "--workers", "2", "--engine", engine]
    # one shard's worker dies after its first batch: the shard runs again
    run = _batch_cli([*argv, "--shard-s", str(SHARD_S)], fault="long.mcap:1")
    assert run.returncode == 0, run.stderr
    assert len(_died(out)) == 1
    results = {Path(r["log"]).name: r for r in json.loads((out / "results.json").read_text())}
    rec = results["long.mcap"]
    task = json.loads((out / RUNS_DIR / rec["id"] / RESULT_FILE).read_text())
    assert task["shards"] == 3
    centres = Path(rec["outputs"]["centres"])
    assert centres_log_content(centres) == centres_log_content(long_log["centres"])
    assert centres.read_bytes() == long_log["centres"].read_bytes()
    seq_doc = json.loads((long_log["calib"] / "long.calib.json").read_text())
    assert _poses(rec) == {
        s["sensor"]: (s["parent_from_child"], s.get("uncertainty")) for s in seq_doc["sensors"]
    }
    one = json.loads((out / RUNS_DIR / results[short.name]["id"] / RESULT_FILE).read_text())
    assert one["shards"] == 0 and one["status"] == "ok"
    assert not (centres.parent / "shards").exists()  # merged, then removed


def test_progress_is_a_bar_on_a_terminal_and_lines_elsewhere(tmp_path: Path) -> None:
    import io

    bad = tmp_path / "bad.mcap"
    bad.write_text("not a log")

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    for stream, bar in ((io.StringIO(), False), (Terminal(), True)):
        summary = run_batch(collect_items([bad]), RunOptions(), tmp_path / "out", stream=stream)
        assert [r["status"] for r in summary.results] == ["failed"]
        text = stream.getvalue()
        assert "[1/1] failed" in text and "not an MCAP file" in text
        assert ("batch: 100%" in text and "failed=1" in text) == bar
    quiet = io.StringIO()
    run_batch(collect_items([bad]), RunOptions(), tmp_path / "out", stream=quiet, quiet=True)
    assert quiet.getvalue() == ""


def test_saved_shards_are_kept_and_only_missing_ones_detected(
    long_log: dict[str, Path], tmp_path: Path
) -> None:
    # the tasks of one sharded log, driven by hand as the scheduler does, with a driver
    # that "dies" after two shards: the next call asks only for the third
    item = make_item(long_log["log"])
    opts = RunOptions(quiet=True)
    first = process_item(item, opts, tmp_path, SHARD_S)
    assert first["status"] == "sharded" and first["missing"] == [0, 1, 2]
    assert not (tmp_path / RUNS_DIR / item.id / RESULT_FILE).exists()
    done = [process_shard(item, opts, tmp_path, i) for i in (0, 1)]
    assert all(d["frames"] > 0 and "error" not in d for d in done)
    assert process_shard(item, opts, tmp_path, 0)["frames"] == 0  # saved: not detected again
    assert process_item(item, opts, tmp_path, SHARD_S)["missing"] == [2]
    process_shard(item, opts, tmp_path, 2)
    rec = process_item(item, opts, tmp_path, SHARD_S)
    assert rec["status"] == "ok" and rec["shards"] == 3
    assert Path(rec["outputs"]["centres"]).read_bytes() == long_log["centres"].read_bytes()
    # the merged centres log is the detection stage's output: a re-run reuses it
    again = process_item(item, opts, tmp_path, SHARD_S)
    assert again["stages"] == {"detect": "reused", "calibrate": "reused"}


def _without_message_index(src: Path, dst: Path) -> None:
    """A copy of ``src`` (every schema, channel, message, metadata record and attachment)
    written with chunk indexes but no message index records."""
    from mcap.records import Attachment, Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import IndexType, Writer

    with open(src, "rb") as f, open(dst, "wb") as out:
        writer = Writer(out, index_types=IndexType.CHUNK | IndexType.METADATA)
        writer.start(profile="", library="test")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        for rec in StreamReader(f).records:
            if isinstance(rec, Schema) and rec.id not in schemas:
                schemas[rec.id] = writer.register_schema(rec.name, rec.encoding, rec.data)
            elif isinstance(rec, Channel) and rec.id not in channels:
                channels[rec.id] = writer.register_channel(
                    rec.topic, rec.message_encoding, schemas.get(rec.schema_id, 0), rec.metadata
                )
            elif isinstance(rec, Message):
                writer.add_message(
                    channels[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence
                )
            elif isinstance(rec, Metadata):
                writer.add_metadata(rec.name, rec.metadata)
            elif isinstance(rec, Attachment):
                writer.add_attachment(
                    rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data
                )
        writer.finish()


def _read_stamps(log: Path) -> dict[str, list[int]]:
    """Each camera's log times in the order the log reader yields them (the truth)."""
    reader = open_log(log)
    rig = reader.require_rig()
    by_topic = {s.topics.image: s.name for s in rig.sensors if s.modality.is_camera}
    out: dict[str, list[int]] = {n: [] for n in by_topic.values()}
    for m in reader.messages(topics=list(by_topic)):
        out[by_topic[m.topic]].append(m.log_time_ns)
    return out


def test_shard_plan_from_the_message_index_equals_the_plan_from_reading(
    long_log: dict[str, Path],
    logs: dict[str, Path],
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from ballcal.detect import shards as shards_mod

    log = long_log["log"]
    rig = open_log(log).require_rig()
    topics = {s.topics.image: s.name for s in rig.sensors if s.modality.is_camera}
    truth = _read_stamps(log)
    assert indexed_stamps(log, topics) == truth
    assert sum(map(len, truth.values())) > 4 * 32  # several batches per camera
    monkeypatch.setattr(shards_mod, "AUTO_MIN_SHARD_IMAGES", 64)
    lengths: list[tuple[float | Literal["auto"], int]] = [(0.35, 1), (0.8, 1), (10.0, 1)]
    lengths += [("auto", 2), ("auto", 3)]
    indexed = {k: plan_shards(log, k[0], workers=k[1]) for k in lengths}
    # the same plans when the planner has to read the log's messages
    with monkeypatch.context() as m:
        m.setattr(shards_mod, "indexed_stamps", lambda *a: None)
        assert {k: plan_shards(log, k[0], workers=k[1]) for k in lengths} == indexed
    # a log written without message indexes: no index to use, the messages are read
    bare = tmp_path / "bare.mcap"
    _without_message_index(log, bare)
    assert indexed_stamps(bare, topics) is None
    assert _read_stamps(bare) == truth
    assert plan_shards(bare, SHARD_S) == indexed[(0.8, 1)]
    # a truncated log has no summary: no index
    cut = open_log(logs["good0"]).require_rig()
    cut_topics = {s.topics.image: s.name for s in cut.sensors if s.modality.is_camera}
    assert indexed_stamps(logs["truncated"], cut_topics) is None


def test_auto_shard_length_depends_on_the_log_and_worker_count_only(
    long_log: dict[str, Path], monkeypatch: pytest.MonkeyPatch
) -> None:
    from ballcal.detect import shards as shards_mod

    period = 33_333_333  # 30 fps
    times = {f"cam{c}": [c * 1000 + i * period for i in range(600)] for c in range(4)}
    span = 3 * 1000 + 599 * period + 1
    assert AUTO_MIN_SHARD_IMAGES == 512
    # k = min(workers, 2400 images // 512 = 4) shards of equal log time; k = 1: one task
    assert auto_shard_ns(times, 1) is None
    for workers, k in ((2, 2), (3, 3), (4, 4), (16, 4)):
        assert auto_shard_ns(times, workers) == -(-span // k)
    few = {name: t[:100] for name, t in times.items()}  # 400 images: less than one shard
    assert auto_shard_ns(few, 8) is None
    # on a real log (shards of at least 64 images here): k equal shards, whole batches,
    # every frame once; the same plan every time
    monkeypatch.setattr(shards_mod, "AUTO_MIN_SHARD_IMAGES", 64)
    log = long_log["log"]
    images = sum(map(len, _read_stamps(log).values()))
    for workers in (1, 2, 3, 16):
        plan = plan_shards(log, "auto", workers=workers)
        assert len(plan) == max(1, min(workers, images // 64))
        assert sum(s.frames for s in plan) == images
        assert plan == plan_shards(log, "auto", workers=workers)


def test_auto_shards_merge_bit_for_bit(
    long_log: dict[str, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from ballcal.detect import shards as shards_mod
    from ballcal.replay.batch import Sharding

    monkeypatch.setattr(shards_mod, "AUTO_MIN_SHARD_IMAGES", 64)
    item = make_item(long_log["log"])
    opts = RunOptions(quiet=True)
    auto = Sharding("auto", 2)
    first = process_item(item, opts, tmp_path, auto)
    assert first["status"] == "sharded" and first["missing"] == [0, 1]
    for i in first["missing"]:
        assert "error" not in process_shard(item, opts, tmp_path, i)
    rec = process_item(item, opts, tmp_path, auto)
    assert rec["status"] == "ok" and rec["shards"] == 2
    assert Path(rec["outputs"]["centres"]).read_bytes() == long_log["centres"].read_bytes()


def test_shard_s_auto_on_the_cli(long_log: dict[str, Path], tmp_path: Path) -> None:
    # 70 frames of lab4 (< 1024 camera images): one task on any worker count
    out = tmp_path / "out"
    run = _batch_cli([str(long_log["log"]), "-o", str(out), "--workers", "2", "--shard-s", "auto"])
    assert run.returncode == 0, run.stderr
    [rec] = json.loads((out / "results.json").read_text())
    task = json.loads((out / RUNS_DIR / rec["id"] / RESULT_FILE).read_text())
    assert task["status"] == "ok" and task["shards"] == 0
    assert Path(rec["outputs"]["centres"]).read_bytes() == long_log["centres"].read_bytes()
    bad = _batch_cli([str(long_log["log"]), "-o", str(out), "--shard-s", "soon"])
    assert bad.returncode == 2 and "--shard-s" in bad.stderr and "Traceback" not in bad.stderr


def test_a_failed_shard_detects_its_log_in_one_task(
    long_log: dict[str, Path], tmp_path: Path
) -> None:
    from mcap.reader import make_reader

    # a chunk of camera images damaged in the middle of the log: the index-based plan
    # still counts its frames, so the shard over it fails; the log is detected whole,
    # as `ballcal run` does (skipping the chunk, with a warning)
    data = bytearray(long_log["log"].read_bytes())
    with open(long_log["log"], "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    image_ids = {cid for cid, ch in summary.channels.items() if ch.topic.endswith("/image")}
    chunks = sorted(
        (c for c in summary.chunk_indexes if image_ids & set(c.message_index_offsets)),
        key=lambda c: c.chunk_start_offset,
    )
    chunk = chunks[len(chunks) // 2]
    data[chunk.chunk_start_offset + chunk.chunk_length // 2] ^= 0xFF
    log = tmp_path / "in" / "damaged.mcap"
    log.parent.mkdir()
    log.write_bytes(bytes(data))
    assert main(["run", str(log), "-o", str(tmp_path / "seq"), "--quiet"]) == 0
    truth = (tmp_path / "seq" / "damaged.centres.mcap").read_bytes()
    assert len(plan_shards(log, SHARD_S)) == 3
    summary_b = run_batch([make_item(log)], RunOptions(), tmp_path / "out", shard_s=SHARD_S)
    [rec] = summary_b.results
    assert rec["status"] == "ok", rec["error"]
    assert any("damaged chunk" in w for w in rec["warnings"])
    task = json.loads((tmp_path / "out" / RUNS_DIR / rec["id"] / RESULT_FILE).read_text())
    assert task["shards"] == 0  # detected in one task
    assert Path(rec["outputs"]["centres"]).read_bytes() == truth
    assert not (Path(rec["outputs"]["centres"]).parent / "shards").exists()
