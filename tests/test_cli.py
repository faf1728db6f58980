"""The ``ballcal`` command line: every command has a working ``--help``; errors are one line."""

from __future__ import annotations

import subprocess
import sys

import pytest

from ballcal.replay.cli import COMMAND_ORDER, build_parser, main


def test_help_lists_every_command_in_workflow_order(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0
    out = capsys.readouterr().out
    positions = [out.index(f"\n    {name}") for name in COMMAND_ORDER]
    assert positions == sorted(positions)


@pytest.mark.parametrize("command", COMMAND_ORDER)
def test_every_command_has_help(command: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main([command, "--help"])
    assert info.value.code == 0
    assert "usage: ballcal " + command in capsys.readouterr().out


def test_registered_commands_are_all_ordered() -> None:
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    assert set(sub.choices) == set(COMMAND_ORDER)  # type: ignore[arg-type]


def test_no_command_prints_help_and_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert "usage: ballcal" in capsys.readouterr().out


def test_known_error_is_one_line_without_traceback() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "ballcal.replay", "info", "/nonexistent/log.mcap"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1
    assert proc.stderr.strip() == "ballcal info: error: /nonexistent/log.mcap: log file not found"


def test_version() -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "ballcal.replay", "--version"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0 and proc.stdout.startswith("ballcal ")


@pytest.mark.parametrize(
    ("argv", "fragment"),
    [
        (
            ["simulate", "lab4", "-o", "x.mcap", "--frames", "0"],
            "--frames: expected an integer >= 1",
        ),
        (
            ["simulate", "lab4", "-o", "x.mcap", "--speed", "inf"],
            "--speed: expected a finite number",
        ),
        (["run", "x.mcap", "--tolerance-ms", "nan"], "--tolerance-ms: expected a finite number"),
        (
            ["calibrate", "x.mcap", "--gross-outlier", "-1"],
            "--gross-outlier: expected a number >= 0",
        ),
        (
            ["capture", "r.yaml", "-o", "x.mcap", "--quality", "500"],
            "expected a JPEG quality 1-100",
        ),
        (["detect", "x.mcap", "--workers", "0"], "--workers: expected an integer >= 1"),
    ],
)
def test_bad_option_values_are_usage_errors(
    argv: list[str], fragment: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    assert fragment in capsys.readouterr().err
