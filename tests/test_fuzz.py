"""Damaged logs: fuzzed inputs give a clean error or a recovered result with a warning,
never a traceback and never a silently moved sensor (``tests/fuzzing.py``; the longer run
with a table is ``bench/fuzz.py``)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.fuzzing import MUTATIONS, ODD_VALUES, fuzz_file, mutate, rig_leaves, run_cli


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path, Path]:
    """A 12-frame lab4 capture log, its centres log and the clean calibration JSON."""
    from ballcal.capture import simulate
    from ballcal.schemas import load_rig
    from tests.conftest import RIGS

    d = tmp_path_factory.mktemp("fuzz")
    log = d / "clean.mcap"
    simulate(load_rig(RIGS / "lab4.yaml"), log, frames=12, seed=1, clutter="none")
    centres = d / "clean.centres.mcap"
    calib = d / "clean.calib.json"
    assert run_cli(["detect", str(log), "-o", str(centres), "--quiet"])[0] == 0
    assert run_cli(["calibrate", str(centres), "-o", str(calib), "--quiet"])[0] == 0
    return log, centres, calib


@settings(
    max_examples=30,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(kind=st.sampled_from(MUTATIONS), seed=st.integers(0, 10_000))
def test_damaged_centres_logs(
    logs: tuple[Path, Path, Path], tmp_path_factory: pytest.TempPathFactory, kind: str, seed: int
) -> None:
    _, centres, calib = logs
    work = tmp_path_factory.mktemp("case")
    cmds = {
        "info": lambda f, w: ["info", str(f)],
        "calibrate": lambda f, w: ["calibrate", str(f), "-o", str(w / "out.json"), "--quiet"],
    }
    for r in fuzz_file(centres, cmds, kind, seed, work, calib):
        assert r.outcome in ("clean-error", "recovered"), r


@pytest.mark.parametrize("kind", MUTATIONS)
def test_damaged_capture_logs(logs: tuple[Path, Path, Path], tmp_path: Path, kind: str) -> None:
    log = logs[0]
    cmds = {
        "info": lambda f, w: ["info", str(f)],
        "detect": lambda f, w: ["detect", str(f), "-o", str(w / "c.centres.mcap"), "--quiet"],
    }
    for seed in range(2):
        for r in fuzz_file(log, cmds, kind, seed, tmp_path / f"s{seed}"):
            assert r.outcome in ("clean-error", "recovered"), r


def _chunk_offsets(path: Path) -> list[tuple[int, int]]:
    from mcap.reader import make_reader

    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return sorted((c.chunk_start_offset, c.chunk_length) for c in summary.chunk_indexes)


def test_zeroed_chunk_is_skipped_and_named_through_to_the_calibration(
    logs: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    """A zeroed stretch inside one chunk of the capture log (its CRC now fails): detection
    skips that chunk, names it, and the calibration carries the damage as a warning. Before
    chunk CRCs were checked this was a zstd traceback, or, with uncompressed chunks,
    detections from zeroed images used silently."""
    log = logs[0]
    chunks = _chunk_offsets(log)
    assert len(chunks) >= 3
    off, length = chunks[len(chunks) // 2]
    data = bytearray(log.read_bytes())
    data[off + length // 2 : off + length // 2 + 64] = bytes(64)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    code, out, _ = run_cli(["info", str(bad)])
    assert code == 0 and f"damaged chunk at byte {off}" in out
    centres = tmp_path / "bad.centres.mcap"
    code, _, err = run_cli(["detect", str(bad), "-o", str(centres), "--json"])
    assert code == 0, err
    calib = tmp_path / "bad.calib.json"
    code, _, err = run_cli(["calibrate", str(centres), "-o", str(calib), "--quiet"])
    assert code == 0, err
    warnings = json.loads(calib.read_text())["warnings"]
    assert any("damaged" in w and f"byte {off}" in w for w in warnings), warnings


def test_changed_digit_in_the_embedded_rig_is_an_error(
    logs: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    """The rig metadata record has no CRC of its own: its SHA-256 catches one changed digit
    (which used to move every sensor silently)."""
    centres = logs[1]
    data = centres.read_bytes()
    at = data.index(b"t_m: [0.45")  # mono's nominal translation in the embedded rig YAML
    bad = tmp_path / "rig.centres.mcap"
    bad.write_bytes(data[:at] + b"t_m: [0.46" + data[at + 10 :])
    code, _, err = run_cli(["calibrate", str(bad), "-o", str(tmp_path / "o.json"), "--quiet"])
    assert code == 1 and "embedded rig is damaged" in err
    code, out, _ = run_cli(["info", str(bad)])
    assert code == 0 and "embedded rig is damaged" in out


def test_recover_salvages_the_chunks_after_a_damaged_one(
    logs: tuple[Path, Path, Path], tmp_path: Path
) -> None:
    """Zeroed bytes that break the record framing in the middle of the file (and the summary
    gone): recovery resynchronises on the next whole chunk instead of stopping."""
    from ballcal.schemas import open_log

    log = logs[0]
    chunks = _chunk_offsets(log)
    off, _ = chunks[len(chunks) // 3]
    data = bytearray(log.read_bytes())
    data[off : off + 4096] = bytes(4096)  # the chunk's opcode and length are gone
    cut = bytes(data)[: chunks[-1][0]]  # and the summary with the last chunk
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(cut)
    reader = open_log(bad)
    assert reader.recovery is not None and reader.recovery.damaged
    n_after = sum(1 for m in reader.messages() if m.topic.endswith("/image"))
    total = sum(t.message_count for n, t in open_log(log).topics().items() if n.endswith("/image"))
    before = sum(1 for m in open_log(log).messages() if m.topic.endswith("/image"))
    assert before == total
    # everything but the damaged chunk and the dropped last one is back
    assert n_after >= total * (1 - 3 / len(chunks)), (n_after, total, len(chunks))
    assert "damaged" in reader.recovery.describe(bad)


def test_mutations_are_seeded() -> None:
    data = bytes(range(256)) * 100
    for kind in MUTATIONS:
        assert mutate(data, kind, 3) == mutate(data, kind, 3)


@pytest.mark.parametrize("command", ["detect", "calibrate"])
def test_disk_full_is_one_line_and_leaves_no_complete_looking_output(
    logs: tuple[Path, Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch, command: str
) -> None:
    """ENOSPC in the middle of writing: exit 1 with one line naming the problem, and no
    output file (or temporary) left behind that could be taken for a finished one."""
    import errno
    import shutil

    from ballcal.schemas import log as log_mod

    log, centres, _ = logs
    src = tmp_path / ("in.mcap" if command == "detect" else "in.centres.mcap")
    shutil.copy(log if command == "detect" else centres, src)
    out = tmp_path / ("out.centres.mcap" if command == "detect" else "out.calib.yaml")
    calls = {"n": 0}
    after = 3 if command == "detect" else 0  # the calibration log holds few messages
    real_write = log_mod.LogWriter.write

    def full(self: object, *args: object, **kwargs: object) -> None:
        calls["n"] += 1
        if calls["n"] > after:
            raise OSError(errno.ENOSPC, "No space left on device")
        real_write(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(log_mod.LogWriter, "write", full)
    argv = [command, str(src), "-o", str(out), "--quiet"]
    if command == "calibrate":
        argv += ["--log", str(tmp_path / "out.calib.mcap")]
    code, _, err = run_cli(argv)
    assert code == 1, err
    lines = [ln for ln in err.strip().splitlines() if ln]
    assert len(lines) == 1 and "No space left on device" in lines[0], err
    left = sorted(p.name for p in tmp_path.iterdir() if p != src)
    assert left == [], left


@settings(max_examples=40, deadline=None, derandomize=True)
@given(data=st.data())
def test_a_rig_check_rig_accepts_simulates_and_runs_or_fails_cleanly(data: st.DataObject) -> None:
    """Mutated rig YAML (a value replaced by an odd one, or a key deleted): either the
    validator (what `check-rig` runs) refuses it in one clean error, or `simulate` and `run`
    on it end with exit 0 or one clean error — never a traceback."""
    import tempfile

    import yaml

    from ballcal.schemas import SchemaError, load_rig, parse_rig, rig_to_dict
    from tests.conftest import RIGS

    doc = rig_to_dict(load_rig(RIGS / "lab4.yaml"))
    paths = [p for p in rig_leaves(doc) if p]
    path = data.draw(st.sampled_from(paths))
    parent: object = doc
    for key in path[:-1]:
        parent = parent[key]  # type: ignore[index]
    if data.draw(st.booleans()) and isinstance(parent, dict):
        del parent[path[-1]]
    else:
        parent[path[-1]] = data.draw(st.sampled_from(ODD_VALUES))  # type: ignore[index]
    text = yaml.safe_dump(doc, sort_keys=False)
    try:
        parse_rig(text, origin="fuzzed")
    except SchemaError:
        return  # refused up front: what check-rig reports
    with tempfile.TemporaryDirectory() as tmp:
        rig = Path(tmp) / "rig.yaml"
        rig.write_text(text)
        log = Path(tmp) / "x.mcap"
        code, _, err = run_cli(["simulate", str(rig), "-o", str(log), "--frames", "3", "-q"])
        assert code in (0, 1) and "Traceback" not in err, err
        if code == 0:
            code, _, err = run_cli(["run", str(log), "-q"])
            assert code in (0, 1) and "Traceback" not in err, err
