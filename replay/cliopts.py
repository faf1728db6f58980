"""The options every ``ballcal`` command spells the same way, and their output helpers.

* ``-q/--quiet``: no progress and no human-readable report (errors stay).
* ``--json [FILE]``: a machine-readable document, to FILE or, with no FILE, to stdout
  (the human-readable report then goes to stderr or is left out).
* ``--rrd FILE``: a Rerun recording written to FILE.

``tests/test_cli_conventions.py`` walks the whole parser and fails on a command that
spells these differently, or on any option without help text.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from ballcal.replay.errors import ReplayError

STDOUT = "-"
"""The value of ``--json`` given without a file: write to stdout."""


def add_quiet(p: argparse.ArgumentParser, what: str = "no progress and no report") -> None:
    """``-q/--quiet``."""
    p.add_argument("-q", "--quiet", action="store_true", help=what)


def add_json(p: argparse.ArgumentParser, what: str) -> None:
    """``--json [FILE]``: ``args.json`` is None (not given), ``STDOUT`` or the file path."""
    p.add_argument(
        "--json",
        nargs="?",
        const=STDOUT,
        default=None,
        metavar="FILE",
        help=f"write {what} as JSON to FILE, or to stdout when no FILE is given",
    )


def add_rrd(
    p: argparse.ArgumentParser | Any,
    what: str,
    *,
    default: str | None = None,
    type: Any = None,
) -> None:
    """``--rrd FILE``: a Rerun recording (``p`` may be a mutually exclusive group)."""
    kwargs: dict[str, Any] = {"default": default, "metavar": "FILE", "help": what}
    if type is not None:
        kwargs["type"] = type
    p.add_argument("--rrd", **kwargs)


def json_to_stdout(value: str | None) -> bool:
    """True when ``--json`` was given without a file."""
    return value == STDOUT


def write_json(target: str | Path | None, doc: Any, *, indent: int | None = 2) -> None:
    """Write ``doc`` as JSON to stdout (``target`` is ``STDOUT``) or to the file ``target``
    (atomically; a ``ReplayError`` naming it when it cannot be written). None: nothing."""
    if target is None:
        return
    text = json.dumps(doc, indent=indent) + "\n"
    if str(target) == STDOUT:
        sys.stdout.write(text)
        sys.stdout.flush()
        return
    from ballcal.schemas.safeio import write_text_atomic

    path = Path(target)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ReplayError(f"--json {path}: folder {parent} does not exist")
    try:
        write_text_atomic(path, text)
    except OSError as exc:
        raise ReplayError(f"--json {path}: cannot write: {exc.strerror}") from exc


class DeprecatedAlias(argparse.Action):
    """A hidden old spelling of an option: stores into the new option's ``dest`` and
    prints one deprecation line on stderr."""

    def __init__(self, option_strings: list[str], dest: str, *, new: str, **kwargs: Any) -> None:
        self.new = new
        super().__init__(option_strings, dest, help=argparse.SUPPRESS, **kwargs)

    def __call__(
        self,
        parser: argparse.ArgumentParser,
        namespace: argparse.Namespace,
        values: Any,
        option_string: str | None = None,
    ) -> None:
        print(
            f"{parser.prog}: warning: {option_string} is deprecated; use {self.new}",
            file=sys.stderr,
        )
        setattr(namespace, self.dest, values)


def default_text(value: Any) -> str:
    """How a default value reads in help text (``25`` for 25.0, a path as its text)."""
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, list | tuple):
        return ",".join(default_text(v) for v in value)
    return str(value)


def shows_default(action: argparse.Action) -> bool:
    """True when ``action`` needs no shown default (a flag, none, a positional) or its help
    already says it (the word ``default`` and the value)."""
    default = action.default
    if (
        default is None
        or isinstance(default, bool)
        or default == []
        or default is argparse.SUPPRESS
        or not action.option_strings
    ):
        return True
    text = action.help or ""
    return "%(default)" in text or ("default" in text and default_text(default) in text)


class DefaultsFormatter(argparse.HelpFormatter):
    """Help formatter that appends each option's default where its help text does not
    already say it (flags and options without a default show none)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if shows_default(action):
            return text
        return f"{text} (default: {default_text(action.default).replace('%', '%%')})"
