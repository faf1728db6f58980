"""``ballcal replay --spawn``: the viewer beside this Python, one line when headless."""

from __future__ import annotations

import os
import stat
import sys
from pathlib import Path

import pytest

from ballcal.replay.cli import main
from ballcal.replay.commands import replay_cmd


def _fake_viewer(folder: Path) -> Path:
    exe = folder / ("rerun.exe" if os.name == "nt" else "rerun")
    exe.write_text("#!/bin/sh\nexit 0\n", encoding="utf-8")
    exe.chmod(exe.stat().st_mode | stat.S_IXUSR)
    return exe


def test_viewer_beside_the_python_is_found_without_path(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A venv's bin/ need not be on PATH: the viewer beside sys.executable is used."""
    bindir = tmp_path / "venv" / "bin"
    bindir.mkdir(parents=True)
    viewer = _fake_viewer(bindir)
    monkeypatch.setattr(sys, "executable", str(bindir / "python"))
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    assert replay_cmd.find_viewer() == viewer
    other = tmp_path / "elsewhere"
    other.mkdir()
    on_path = _fake_viewer(other)
    viewer.unlink()
    monkeypatch.setenv("PATH", str(other))
    assert replay_cmd.find_viewer() == on_path  # then PATH
    on_path.unlink()
    assert replay_cmd.find_viewer() is None


def test_this_venv_has_its_viewer() -> None:
    """The dev install (rerun-sdk) puts the viewer beside this interpreter."""
    found = replay_cmd.find_viewer()
    assert found is not None and found.parent == Path(sys.executable).parent


@pytest.mark.skipif(sys.platform.startswith(("win", "darwin")), reason="X11/Wayland only")
def test_headless_spawn_is_one_line_suggesting_serve_web(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    log = tmp_path / "any.mcap"
    log.write_bytes(b"")  # refused before the log is read
    assert main(["replay", str(log), "--spawn"]) == 1
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and captured.out == ""
    assert "needs a display" in err[0] and "--serve-web" in err[0]


@pytest.mark.skipif(sys.platform.startswith(("win", "darwin")), reason="X11/Wayland only")
def test_spawn_without_a_viewer_is_one_line(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("DISPLAY", ":99")
    monkeypatch.setattr(sys, "executable", str(tmp_path / "python"))
    monkeypatch.setenv("PATH", str(tmp_path))
    log = tmp_path / "any.mcap"
    log.write_bytes(b"")
    assert main(["replay", str(log), "--spawn"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no Rerun viewer found" in err[0] and "--serve-web" in err[0]
