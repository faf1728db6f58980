"""Outputs written safely and stage outputs trusted only when valid.

* a stage output that another log (or an edit) produced is recomputed, even with the
  same size and mtime;
* two ``ballcal run``s on one log: no crash, no broken output, the second reuses;
* a symlink planted at a temporary's name is never followed (``recover``, ``detect``).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ballcal.replay.cli import main
from ballcal.replay.pipeline import RunOptions, run_pipeline
from ballcal.replay.stages import content_digest
from ballcal.schemas import LogWriter, open_log
from ballcal.schemas.safeio import atomic_output, create_temp, exclusive_lock, write_text_atomic


@pytest.fixture(scope="module")
def logs(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Two 90-frame simulated lab4 logs of different seeds (different ball tracks)."""
    from ballcal.capture import simulate
    from ballcal.schemas import load_rig
    from tests.conftest import RIGS

    d = tmp_path_factory.mktemp("safe")
    rig = load_rig(RIGS / "lab4.yaml")
    a, b = d / "a.mcap", d / "b.mcap"
    simulate(rig, a, frames=90, seed=3)
    simulate(rig, b, frames=90, seed=4)
    return a, b


def _copy(src: Path, folder: Path, name: str = "lab.mcap") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    dst = folder / name
    shutil.copy2(src, dst)
    return dst


def _swap_in(src: Path, dst: Path) -> None:
    """Copy ``src`` over ``dst`` keeping ``dst``'s mtime (what a careless copy can do)."""
    st = dst.stat()
    shutil.copyfile(src, dst)
    os.utime(dst, ns=(st.st_atime_ns, st.st_mtime_ns))


# --------------------------------------------------------------------------- stage cache


def test_content_digest_sees_every_byte_and_caches_by_stat(tmp_path: Path) -> None:
    a, b = tmp_path / "a.bin", tmp_path / "b.bin"
    data = bytearray(os.urandom(3 << 20))
    a.write_bytes(bytes(data))
    data[(3 << 20) // 2] ^= 0xFF  # in the middle: outside the first and last MiB
    b.write_bytes(bytes(data))
    os.utime(a, ns=(1, 1))
    os.utime(b, ns=(1, 1))
    assert content_digest(a) != content_digest(b)

    cache: dict[str, object] = {}
    da = content_digest(a, cache)
    assert content_digest(a, cache) == da and len(cache) == 1
    _swap_in(b, a)  # same size and mtime; ctime changes
    assert a.stat().st_mtime_ns == 1
    assert content_digest(a, cache) == content_digest(b) != da


def test_foreign_centres_with_same_mtime_are_recomputed(
    logs: tuple[Path, Path], tmp_path: Path
) -> None:
    """The issue's case: LOG.centres.mcap replaced by another log's after a run."""
    log = _copy(logs[0], tmp_path / "a")
    other = _copy(logs[1], tmp_path / "b")
    first = run_pipeline(log, RunOptions(quiet=True, method="spw"))
    foreign = run_pipeline(other, RunOptions(quiet=True, method="spw"))
    _swap_in(foreign.centres, first.centres)
    said: list[str] = []
    again = run_pipeline(log, RunOptions(quiet=True, method="spw"), say=said.append)
    assert [s.ran for s in again.stages] == [True, True], said
    assert any("detect     stale" in line for line in said), said
    for sensor, m in first.estimates["spw"].items():
        np.testing.assert_allclose(again.estimates["spw"][sensor], m, atol=1e-9)
    meta = open_log(again.centres).metadata["ballcal.log"]
    assert meta["input_sha256"] == content_digest(log)
    # and now it is trusted again
    third = run_pipeline(log, RunOptions(quiet=True, method="spw"))
    assert [s.ran for s in third.stages] == [False, False]


def test_edited_or_foreign_calibration_is_recomputed(
    logs: tuple[Path, Path], tmp_path: Path
) -> None:
    log = _copy(logs[0], tmp_path / "a")
    other = _copy(logs[1], tmp_path / "b")
    first = run_pipeline(log, RunOptions(quiet=True, method="spw"))
    foreign = run_pipeline(other, RunOptions(quiet=True, method="spw"))
    _swap_in(foreign.calib_json, first.calib_json)
    again = run_pipeline(log, RunOptions(quiet=True, method="spw"))
    assert [s.ran for s in again.stages] == [False, True]
    for sensor, m in first.estimates["spw"].items():
        np.testing.assert_allclose(again.estimates["spw"][sensor], m, atol=1e-9)
    doc = json.loads(again.calib_json.read_text())
    assert doc["provenance"]["input_sha256"] == content_digest(again.centres)


def test_swapped_capture_log_reruns_detection(logs: tuple[Path, Path], tmp_path: Path) -> None:
    log = _copy(logs[0], tmp_path)
    run_pipeline(log, RunOptions(quiet=True, method="spw"))
    _swap_in(logs[1], log)
    again = run_pipeline(log, RunOptions(quiet=True, method="spw"))
    assert [s.ran for s in again.stages] == [True, True]


# --------------------------------------------------------------------------- concurrency


def _ballcal(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "ballcal.replay", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_two_concurrent_runs_on_one_log(logs: tuple[Path, Path], tmp_path: Path) -> None:
    log = _copy(logs[0], tmp_path)
    procs = [_ballcal("run", str(log), "--quiet", "--method", "spw") for _ in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (_out, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, err
        assert "Traceback" not in err
    errs = "".join(err for _, err in outs)
    assert "waiting for another run" in errs
    assert errs.count("detect     ran") == 1 and errs.count("detect     reused") == 1
    assert not list(tmp_path.glob("*.partial"))
    assert open_log(tmp_path / "lab.centres.mcap").require_rig().name == "lab4"
    third = run_pipeline(log, RunOptions(quiet=True, method="spw"))
    assert [s.ran for s in third.stages] == [False, False]


def test_run_waits_for_the_lock(logs: tuple[Path, Path], tmp_path: Path) -> None:
    log = _copy(logs[0], tmp_path)
    with exclusive_lock(tmp_path / "lab.run.lock"):
        proc = _ballcal("run", str(log), "--quiet", "--method", "spw")
        time.sleep(3.0)
        assert proc.poll() is None  # blocked on the lock
        assert not (tmp_path / "lab.centres.mcap").exists()
    _out, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    assert "waiting for another run" in err


def test_concurrent_writers_of_one_target_never_share_a_temporary(tmp_path: Path) -> None:
    target = tmp_path / "out.mcap"
    w1 = LogWriter(target, atomic=True)
    w2 = LogWriter(target, atomic=True)
    w1.add_metadata("x", {"a": "1"})
    w2.add_metadata("x", {"a": "2"})
    w1.close()
    w2.close()
    assert open_log(target).metadata["x"] == {"a": "2"}
    assert [p.name for p in tmp_path.iterdir()] == ["out.mcap"]


# --------------------------------------------------------------------------- symlinks


def _plant(tmp_path: Path, name: str) -> Path:
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    (tmp_path / name).symlink_to(victim)
    return victim


def test_recover_does_not_follow_a_planted_partial(
    logs: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _copy(logs[0], tmp_path)
    victim = _plant(tmp_path, "fixed.mcap.partial")
    assert main(["recover", str(log), "-o", str(tmp_path / "fixed.mcap")]) == 0
    assert victim.read_text() == "precious"
    assert open_log(tmp_path / "fixed.mcap").require_rig().name == "lab4"
    assert not list(tmp_path.glob("fixed.mcap.*.partial"))


def test_detect_does_not_follow_a_planted_partial(
    logs: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _copy(logs[0], tmp_path, "x.mcap")
    victim = _plant(tmp_path, "x.centres.mcap.partial")
    before = log.read_bytes()
    assert main(["detect", str(log), "--quiet", "--sensor", "depth"]) == 0
    assert victim.read_text() == "precious"
    assert log.read_bytes() == before
    assert open_log(tmp_path / "x.centres.mcap").kind == "centres"


def test_planted_symlink_at_the_log_partial_is_left_alone(tmp_path: Path) -> None:
    """Same for a log pointing at the input: the input is not overwritten."""
    src = tmp_path / "in.mcap"
    src.write_bytes(b"input")
    (tmp_path / "out.mcap.partial").symlink_to(src)
    with LogWriter(tmp_path / "out.mcap", atomic=True) as w:
        w.add_metadata("x", {"a": "1"})
    assert src.read_bytes() == b"input"
    assert (tmp_path / "out.mcap.partial").is_symlink()


def test_atomic_output_removes_its_temporary_on_failure(tmp_path: Path) -> None:
    target = tmp_path / "t.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_output(target, "w", encoding="utf-8") as f:
        f.write("half")
        raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["t.txt"]
    write_text_atomic(target, "new")
    assert target.read_text() == "new"


def test_temporaries_are_exclusive_and_follow_the_umask(tmp_path: Path) -> None:
    fd, tmp = create_temp(tmp_path / "a.yaml")
    os.close(fd)
    assert tmp.parent == tmp_path and tmp.name.startswith("a.yaml.") and tmp.suffix == ".partial"
    umask = os.umask(0o022)
    os.umask(umask)
    assert tmp.stat().st_mode & 0o777 == 0o666 & ~umask


# --------------------------------------------------------------------------- bad paths


def _one_line_error(argv: list[str], capsys: pytest.CaptureFixture[str]) -> str:
    capsys.readouterr()
    code = main(argv)
    err = capsys.readouterr().err
    assert code == 1 and err.count("\n") == 1 and "Traceback" not in err, err
    return err.strip()


def test_output_that_is_a_directory(
    logs: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _copy(logs[0], tmp_path / "in")
    out = tmp_path / "out"
    out.mkdir()
    err = _one_line_error(["recover", str(log), "-o", str(out)], capsys)
    assert f"{out}: cannot open for writing: Is a directory" in err
    err = _one_line_error(["detect", str(log), "-o", str(out), "--quiet"], capsys)
    assert "Is a directory" in err
    assert not list(tmp_path.glob("*.partial")) and list(out.iterdir()) == []


def test_run_output_folder_that_is_a_file(
    logs: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    log = _copy(logs[0], tmp_path)
    err = _one_line_error(["run", str(log), "-o", str(log), "--quiet"], capsys)
    assert "cannot create the output folder" in err


@pytest.mark.parametrize("command", ["info", "recover"])
def test_log_that_is_not_a_regular_file(
    command: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    extra = ["-o", str(tmp_path / "o.mcap")] if command == "recover" else []
    for path in ("/dev/zero", str(tmp_path)):
        err = _one_line_error([command, path, *extra], capsys)
        assert f"{path}: not a log file" in err


@pytest.mark.parametrize("which", ["rig", "trajectory", "faults"])
def test_simulate_output_naming_its_own_input_is_refused(tmp_path: Path, which: str) -> None:
    """`simulate -o` naming its own rig, waypoint or faults file would overwrite it."""
    import shutil

    from ballcal.replay.cli import main
    from tests.conftest import RIGS

    rig = tmp_path / "r.yaml"
    shutil.copy(RIGS / "lab4.yaml", rig)
    wp = tmp_path / "wp.txt"
    wp.write_text("0 0 3\n0.5 0 3\n")
    faults = tmp_path / "faults.yaml"
    faults.write_text("drop: 0.01\n")
    target = {"rig": rig, "trajectory": wp, "faults": faults}[which]
    before = target.read_bytes()
    argv = ["simulate", str(rig), "-o", str(target), "--frames", "3", "--quiet"]
    argv += ["--trajectory", str(wp), "--faults", str(faults)]
    assert main(argv) == 1
    assert target.read_bytes() == before
