"""Guards for command outputs: never overwrite an input, fail before the work, not after."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

from ballcal.replay.errors import ReplayError


def check_output(output: str | Path, *inputs: str | Path | None, option: str = "-o") -> Path:
    """Validate an output path before any work: its folder exists and it is no input file.

    Raises ``ReplayError`` naming the option and the path.
    """
    out = Path(output)
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise ReplayError(f"{option} {out}: folder {parent} does not exist")
    if out.exists():
        for given in inputs:
            if given is None:
                continue
            p = Path(given)
            if p.exists() and os.path.samefile(out, p):
                raise ReplayError(
                    f"{option} {out}: that is an input of this command; give another output path"
                )
    return out


def finite_float(text: str) -> float:
    """argparse type: a finite number."""
    try:
        value = float(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from exc
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def non_negative_float(text: str) -> float:
    """argparse type: a finite number >= 0."""
    value = finite_float(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return value


def _int_at_least(text: str, minimum: int) -> int:
    try:
        value = int(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from exc
    if value < minimum:
        raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0."""
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    return _int_at_least(text, 1)


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    return _int_at_least(text, 0)


def jpeg_quality(text: str) -> int:
    """argparse type: a JPEG quality 1-100."""
    value = positive_int(text)
    if value > 100:
        raise argparse.ArgumentTypeError(f"expected a JPEG quality 1-100, got {text!r}")
    return value


def parse_radius(text: str | None) -> float | None:
    """The value of ``--radius`` (``detect``, ``run``): a ball radius in metres replacing
    the one of the rig embedded in the log, or None when the option is absent.

    The one place the option is parsed (a word such as ``estimate`` would be added here).
    A non-number, a non-finite value or one outside ``detect.RADIUS_RANGE_M`` is a
    one-line error (``BallcalError``).
    """
    if text is None:
        return None
    from ballcal.detect import check_radius

    try:
        value = float(text)
    except ValueError as exc:
        raise ReplayError(
            f"--radius {text!r}: expected a ball radius in metres (e.g. --radius 0.12)"
        ) from exc
    return check_radius(value, option="--radius")
