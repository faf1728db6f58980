"""``ballcal recover`` on an intact log, a truncated log and a file that is not MCAP.

The truth is the mcap library's own reader of the source file: the recovered log must
hold exactly its schemas, channels and messages (a complete log is a clean copy).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from ballcal.replay.cli import main
from ballcal.schemas import LogWriter, open_log
from ballcal.schemas.gen import ballcal_pb2
from ballcal.schemas.rig import Rig


def _write_log(path: Path, rig: Rig, n: int = 300) -> None:
    """Two topics, small chunks (several of them), the rig embedded."""
    with LogWriter(path, rig, chunk_size_bytes=4096) as w:
        for i in range(n):
            obs = ballcal_pb2.BallObservation(sensor="rgb", frame_index=i, detected=True)
            obs.centre_m.extend([0.1 * i, 0.2, 1.5])
            w.write("/rgb/ball", obs, 1_000_000 * (i + 1))
            if i % 3 == 0:
                gt = ballcal_pb2.BallGroundTruth(stamp_ns=i, radius_m=0.125)
                w.write("/ground_truth/ball", gt, 1_000_000 * (i + 1) + 1)


def _contents(path: Path) -> dict[str, Any]:
    """What the mcap library reads from a file: summary schemas/channels and messages."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, path
        schemas = sorted((s.name, s.encoding, s.data) for s in summary.schemas.values())
        channels = sorted(
            (c.topic, c.message_encoding, summary.schemas[c.schema_id].name)
            for c in summary.channels.values()
        )
        stats = summary.statistics
        assert stats is not None
        counts = {summary.channels[cid].topic: n for cid, n in stats.channel_message_counts.items()}
        msgs = [
            (ch.topic, m.log_time, m.publish_time, m.data)
            for _, ch, m in reader.iter_messages(log_time_order=False)
        ]
        metadata = sorted(
            (m.name, tuple(sorted(m.metadata.items()))) for m in reader.iter_metadata()
        )
    return {
        "schemas": schemas,
        "channels": channels,
        "counts": counts,
        "messages": msgs,
        "metadata": metadata,
    }


def _info_counts(path: Path, capsys: pytest.CaptureFixture[str]) -> dict[str, int]:
    assert main(["info", str(path), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    return {t["topic"]: t["messages"] for t in report["topics"]}


def test_recover_of_an_intact_log_is_a_clean_copy(
    tmp_path: Path, lab_rig: Rig, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "intact.mcap"
    _write_log(src, lab_rig)
    out = tmp_path / "copy.mcap"
    assert main(["recover", str(src), "-o", str(out)]) == 0
    line = capsys.readouterr().out.strip()
    assert "is complete (nothing lost)" in line and "bytes lost" not in line
    assert "copied 400 messages" in line  # 300 + 100 written above
    a, b = _contents(src), _contents(out)
    assert b["schemas"] == a["schemas"] and len(b["schemas"]) == 2  # no duplicates
    assert b["channels"] == a["channels"] and len(b["channels"]) == 2
    assert b["messages"] == a["messages"]
    assert b["metadata"] == a["metadata"]
    assert b["counts"] == a["counts"] == {"/rgb/ball": 300, "/ground_truth/ball": 100}
    assert _info_counts(out, capsys) == a["counts"]
    log = open_log(out)
    assert not log.truncated and log.rig == lab_rig


def test_recover_of_a_truncated_log_keeps_a_prefix(
    tmp_path: Path, lab_rig: Rig, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "intact.mcap"
    _write_log(src, lab_rig)
    full = _contents(src)
    data = src.read_bytes()
    part = tmp_path / "part.mcap"
    part.write_bytes(data[: len(data) // 2])
    out = tmp_path / "fixed.mcap"
    assert main(["recover", str(part), "-o", str(out)]) == 0
    line = capsys.readouterr().out.strip()
    assert "bytes lost" in line and "is complete" not in line
    got = _contents(out)
    n = len(got["messages"])
    assert 0 < n < len(full["messages"])
    assert got["messages"] == full["messages"][:n]  # a prefix, in order, nothing invented
    assert f"{n} messages recovered" in line
    lost = int(line.split(" bytes lost")[0].split(",")[-1].split(" of ")[0])
    assert lost == len(data) // 2 - open_log(part).recovery.recovered_bytes  # type: ignore[union-attr]
    assert len(got["channels"]) == len(set(got["channels"]))
    counts = _info_counts(out, capsys)
    assert sum(counts.values()) == n
    assert counts == {t: sum(1 for m in got["messages"] if m[0] == t) for t in counts}


def test_recover_of_a_file_that_is_not_mcap_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = tmp_path / "notes.mcap"
    src.write_text("these are not the bytes of an MCAP file\n", encoding="utf-8")
    out = tmp_path / "out.mcap"
    assert main(["recover", str(src), "-o", str(out)]) == 1
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "not an MCAP file" in err[0] and captured.out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.mcap"]  # nothing written
