"""One CLI convention over every ``ballcal`` command: walks the whole parser.

Every option has help text and shows its default; ``-q/--quiet``, ``--json [FILE]``
and ``--rrd FILE`` are spelled the same everywhere; progress writes no carriage
return off a terminal.
"""

from __future__ import annotations

import argparse
import io
import json
import re
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

from ballcal.replay.cli import build_parser, main
from ballcal.replay.cliopts import STDOUT, DefaultsFormatter, default_text, shows_default
from ballcal.replay.progress import Progress

PROGRESS_COMMANDS = {
    "demo",
    "simulate",
    "capture",
    "import",
    "export",
    "detect",
    "calibrate",
    "run",
}
"""Commands with a progress display: each must take -q/--quiet."""

OLD_SPELLINGS = {"--rerun", "--no-progress", "--silent", "--recording"}
"""Spellings of the common flags that must not be shown (at most hidden aliases)."""


def _commands() -> Iterator[tuple[str, argparse.ArgumentParser]]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    seen: set[int] = set()
    for name, p in sub.choices.items():
        if id(p) in seen:  # aliases of one command
            continue
        seen.add(id(p))
        yield name, p


def _visible(p: argparse.ArgumentParser) -> list[argparse.Action]:
    return [
        a
        for a in p._actions
        if a.help is not argparse.SUPPRESS and not isinstance(a, argparse._HelpAction)
    ]


def _option(p: argparse.ArgumentParser, flag: str) -> argparse.Action | None:
    return next((a for a in p._actions if flag in a.option_strings), None)


def test_parser_has_every_command() -> None:
    names = {n for n, _ in _commands()}
    assert PROGRESS_COMMANDS | {"info", "recover", "check-rig", "replay", "mcs"} <= names


@pytest.mark.parametrize("name", sorted(n for n, _ in _commands()))
def test_every_option_has_help_and_shows_its_default(name: str) -> None:
    p = dict(_commands())[name]
    assert p.description or p.format_usage(), name
    missing = [a.option_strings or [a.dest] for a in _visible(p) if not (a.help or "").strip()]
    assert not missing, f"{name}: options without help: {missing}"
    assert p.formatter_class is DefaultsFormatter, name
    text = " ".join(p.format_help().split())
    for a in _visible(p):
        if a.option_strings and not shows_default(a):
            shown = f"(default: {default_text(a.default)})"
            assert shown in text, f"{name} {a.option_strings}: default {a.default!r} not shown"


@pytest.mark.parametrize("name", sorted(n for n, _ in _commands()))
def test_common_flags_are_spelled_the_same(name: str) -> None:
    p = dict(_commands())[name]
    visible_flags = {f for a in _visible(p) for f in a.option_strings}
    assert not visible_flags & OLD_SPELLINGS, f"{name}: {visible_flags & OLD_SPELLINGS}"
    quiet = _option(p, "--quiet")
    if name in PROGRESS_COMMANDS:
        assert quiet is not None, f"{name}: prints progress but has no -q/--quiet"
    if quiet is not None:
        assert set(quiet.option_strings) == {"-q", "--quiet"}, name
        assert isinstance(quiet, argparse._StoreTrueAction), name
    js = _option(p, "--json")
    if js is not None:  # --json [FILE]: stdout when no file is given
        assert js.nargs == "?" and js.const == STDOUT and js.default is None, name
        assert js.metavar == "FILE", name
    rrd = _option(p, "--rrd")
    if rrd is not None:
        assert rrd.nargs is None and rrd.metavar == "FILE", name
    assert _option(p, "-q") is quiet  # -q means nothing else anywhere


def test_json_without_file_is_stdout_and_with_file_is_that_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["paths", "5", "--json"]) == 0
    on_stdout = json.loads(capsys.readouterr().out)
    out = tmp_path / "paths.json"
    assert main(["paths", "5", "--json", str(out)]) == 0
    assert json.loads(out.read_text(encoding="utf-8")) == on_stdout
    assert "Q_N" in capsys.readouterr().out  # the table still printed with a file
    # the counts are Table 1 of the paper (eq. 3): N = 5 -> 1, 3, 6, 6 paths by length
    assert on_stdout["per_length"] == [1, 3, 6, 6]


def test_json_to_a_missing_folder_is_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["paths", "5", "--json", str(tmp_path / "nope" / "x.json")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "does not exist" in err


def test_old_rerun_spelling_is_a_hidden_deprecated_alias(
    capsys: pytest.CaptureFixture[str],
) -> None:
    args = build_parser().parse_args(["detect", "LOG.mcap", "--rerun", "x.rrd"])
    assert args.rrd == "x.rrd"
    assert "--rerun is deprecated; use --rrd" in capsys.readouterr().err
    assert "--rerun" not in dict(_commands())["detect"].format_help()


class _FakeTty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_off_a_terminal_writes_no_carriage_return() -> None:
    stream = io.StringIO()
    with Progress("detect", stream=stream) as progress:
        for i in range(1, 201):
            progress(i, 200)
        progress.status("rgb 30.0 fps")
    text = stream.getvalue()
    assert "\r" not in text
    assert text.count("\n") == 1  # one summary line, no redraws
    assert text.startswith("detect: 200/200 frames in ") and "frames/s" in text
    assert "rgb 30.0 fps" in text


def test_progress_on_a_terminal_redraws_and_quiet_is_silent() -> None:
    tty = _FakeTty()
    with Progress("detect", stream=tty) as progress:
        for i in range(1, 11):
            progress(i, 10)
    assert "\r" in tty.getvalue() and "10/10" in tty.getvalue()
    quiet = _FakeTty()
    with Progress("detect", stream=quiet, quiet=True) as progress:
        progress(5, 10)
    assert quiet.getvalue() == ""


def test_simulate_progress_into_a_file_has_no_carriage_return(tmp_path: Path) -> None:
    import subprocess

    out = tmp_path / "s.mcap"
    log = tmp_path / "stderr.log"
    args = ["--frames", "4", "--clutter", "none"]
    with open(log, "w", encoding="utf-8") as err:
        code = subprocess.call(
            [sys.executable, "-m", "ballcal.replay", "simulate", "lab4", "-o", str(out), *args],
            stderr=err,
            stdout=subprocess.DEVNULL,
        )
    assert code == 0
    text = log.read_bytes()
    assert b"\r" not in text
    assert re.fullmatch(rb"simulate: (\d+)/\1 frames in [0-9.]+ s \([0-9.]+ frames/s\)\n", text)


def test_mcs_json_on_stdout_is_the_file_and_tables_go_to_stderr(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    fast = ["mcs", "--samples", "200", "--sigmas", "0.1"]
    out = tmp_path / "m.json"
    assert main([*fast, "--json", str(out)]) == 0
    with_file = capsys.readouterr()
    assert "Table 4" in with_file.out
    assert main([*fast, "--json"]) == 0
    on_stdout = capsys.readouterr()
    assert json.loads(on_stdout.out) == json.loads(out.read_text(encoding="utf-8"))  # seeded
    assert "Table 4" in on_stdout.err and "Table 4" not in on_stdout.out


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="pseudo-terminal test")
@pytest.mark.parametrize("columns", [0, 100])
def test_progress_on_a_real_terminal_draws_a_bar(columns: int) -> None:
    """A pseudo-terminal, also one that reports no size (0 x 0), gets a redrawn bar."""
    import fcntl
    import os
    import pty
    import struct
    import subprocess
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24 if columns else 0, columns, 0, 0))
    code = (
        "from ballcal.replay.progress import Progress\n"
        "with Progress('detect') as p:\n"
        "    for i in range(1, 11):\n"
        "        p(i, 10)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    out = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # the child closed the terminal
            break
        if not chunk:
            break
        out += chunk
    os.close(master)
    assert proc.wait(timeout=60) == 0
    assert b"detect: 100%" in out and b"10/10" in out and b"frames/s" in out
