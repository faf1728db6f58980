"""Detection is deterministic by construction: the same log gives the same centres log with
1 or 2 workers, beside processes that keep every core busy, and with a clock that races.

The files must be equal byte for byte (a centres log carries no wall-clock fact: no timed
chunk flush, attachment times 0, a summary without timings or worker count); record by
record first (every message, metadata record and attachment), for a readable failure.
"""

from __future__ import annotations

import itertools
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ballcal import capture
from ballcal.detect import detect_log
from ballcal.detect.log import cpu_count
from ballcal.schemas import load_rig
from tests.conftest import RIGS, centres_log_content

FRAMES = 36  # > one batch of 32 frames per sensor, so 2 workers split every sensor


@pytest.fixture(scope="module")
def small_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("determinism") / "lab.mcap"
    capture.simulate(load_rig(RIGS / "lab4.yaml"), path, frames=FRAMES, seed=2, clutter="high")
    return path


@pytest.fixture(scope="module")
def reference(small_log: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("determinism_ref") / "ref.centres.mcap"
    detect_log(small_log, out, workers=1)
    return out


def _assert_same(a: Path, b: Path) -> None:
    ca, cb = centres_log_content(a), centres_log_content(b)
    assert len(ca["messages"]) > 200
    differ = [x[:2] for x, y in zip(ca["messages"], cb["messages"], strict=True) if x != y]
    assert not differ, f"{len(differ)} messages differ, first {differ[:5]}"
    assert ca == cb
    assert a.read_bytes() == b.read_bytes()


def test_same_centres_for_any_worker_count_and_under_load(
    small_log: Path, reference: Path, tmp_path: Path
) -> None:
    # the reference ran on an otherwise idle process; now a busy loop on every core this
    # process may use runs beside detection, with 1 and with 2 workers
    cores = min(cpu_count(), 4)
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(cores)]
    try:
        one = tmp_path / "one.centres.mcap"
        detect_log(small_log, one, workers=1)
        two = tmp_path / "two.centres.mcap"
        detect_log(small_log, two, workers=2)
    finally:
        for p in hogs:
            p.kill()
            p.wait()
    _assert_same(reference, one)
    _assert_same(reference, two)


def test_no_decision_reads_the_clock(
    small_log: Path, reference: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # every reading of the clock is 10 s after the previous one: any budget or timeout in
    # seconds runs out at once (the old 200 ms per-frame budget rejected most frames here)
    ticks = itertools.count()
    monkeypatch.setattr(time, "perf_counter", lambda: 10.0 * next(ticks))
    monkeypatch.setattr(time, "monotonic", lambda: 10.0 * next(ticks))
    monkeypatch.setattr(time, "perf_counter_ns", lambda: 10_000_000_000 * next(ticks))
    monkeypatch.setattr(time, "monotonic_ns", lambda: 10_000_000_000 * next(ticks))
    racing = tmp_path / "racing.centres.mcap"
    summary = detect_log(small_log, racing, workers=1)
    monkeypatch.undo()
    assert summary.elapsed_s > 100.0  # the patched clock was read
    _assert_same(reference, racing)
