"""``ballcal`` command line: a thin layer over typed commands returning exit codes.

Each module in ``replay/commands/`` defines ``register(subparsers)``, adding
one or more subcommands whose handler takes the parsed arguments and returns
an exit code. Known errors (any ``BallcalError``) become one line on stderr.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence

from ballcal.schemas.errors import BallcalError

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130

COMMAND_ORDER = [
    "demo",
    "simulate",
    "capture",
    "import",
    "detect",
    "calibrate",
    "run",
    "batch",
    "replay",
    "evaluate",
    "compare",
    "drift",
    "export",
    "paths",
    "mcs",
    "info",
    "recover",
    "check-rig",
]
"""Order of the commands in ``ballcal --help``: the workflow, then the tools."""


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser, with every command module's subcommands."""
    import ballcal.replay.commands as commands_pkg

    parser = argparse.ArgumentParser(
        prog="ballcal",
        description=(
            "Extrinsic calibration of multi-sensor rigs (RGB, mono, IR and depth cameras) "
            "from a ball moved through the sensors' common view. Logs are MCAP; every "
            "stage can write a Rerun recording."
        ),
        epilog="Run 'ballcal COMMAND --help' for the options of a command.",
    )
    from importlib.metadata import PackageNotFoundError, version

    try:
        ver = version("ballcal")
    except PackageNotFoundError:  # pragma: no cover - running from a plain checkout
        ver = "unknown"
    parser.add_argument("--version", action="version", version=f"ballcal {ver}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(commands_pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"ballcal.replay.commands.{info.name}")
        module.register(sub)
    from ballcal.replay.cliopts import DefaultsFormatter

    for command_parser in sub.choices.values():  # every option shows its default
        command_parser.formatter_class = DefaultsFormatter
    rank = {name: i for i, name in enumerate(COMMAND_ORDER)}
    sub._choices_actions.sort(key=lambda a: rank.get(a.dest, len(rank)))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``ballcal`` console script; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    handler = getattr(args, "handler", None)
    if handler is None:
        parser.print_help()
        return EXIT_USAGE
    try:
        code = handler(args)
    except BallcalError as exc:
        print(f"ballcal {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print(f"ballcal {args.command}: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # The reader of our output went away (e.g. `ballcal info LOG | head`): not an error.
        import os

        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_OK
    except OSError as exc:  # the file system refused: disk full, permissions, I/O error
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"ballcal {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return EXIT_ERROR
    return int(code)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
