"""Python 3.10 (ROS 2 Humble's interpreter) stays supported: no 3.11-only syntax or
standard-library API anywhere in the tree, and the 3.10 stand-in for ``StrEnum`` behaves
as the real one wherever ballcal relies on it."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from ballcal.schemas._compat import StrEnum, StrEnumCompat
from ballcal.schemas.rig import Modality

ROOT = Path(__file__).resolve().parents[1]
VERMIN = [sys.executable, "-c", "import sys, vermin; sys.exit(vermin.main())"]
VERMIN = [sys.executable, "-c", "import sys, vermin; sys.exit(vermin.main())"]
TREES = ["schemas", "capture", "detect", "calibrate", "replay", "bench", "tests"]


def test_declared_floor_is_3_10() -> None:
    text = (ROOT / "pyproject.toml").read_text()
    assert re.search(r'^requires-python = ">=3.10"$', text, re.M)
    assert re.search(r'^target-version = "py310"$', text, re.M)


def test_no_3_11_only_api() -> None:
    """vermin knows each stdlib name's first version (``enum.StrEnum`` 3.11, ``tomllib``
    3.11, ``datetime.UTC`` 3.11, ...), in the package, the benches and the tests
    (the suite runs on 3.10 too)."""
    pytest.importorskip("vermin")
    code = [str(ROOT / t) for t in TREES]
    out = subprocess.run(
        [
            *VERMIN,
            "-t=3.10-",
            "--no-tips",
            "--violations",
            "--eval-annotations",
            "--exclude-regex",
            r"schemas/gen/",
            *code,
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode == 0, out.stdout[-3000:] + out.stderr[-2000:]


def test_vermin_catches_a_3_11_name(tmp_path: Path) -> None:
    """The check above can fail: an unguarded 3.11 import is reported."""
    pytest.importorskip("vermin")
    (tmp_path / "m.py").write_text("from enum import StrEnum\nimport tomllib\n")
    out = subprocess.run(
        [
            *VERMIN,
            "-t=3.10-",
            "--no-tips",
            "--violations",
            str(tmp_path / "m.py"),
        ],
        capture_output=True,
        text=True,
        check=False,
    )
    assert out.returncode != 0
    assert "StrEnum" in out.stdout


@pytest.mark.parametrize("base", [StrEnum, StrEnumCompat])
def test_strenum_stand_in_matches_3_11(base: type) -> None:
    Colour = base("Colour", {"RGB": "rgb", "DEPTH": "depth"})
    member = Colour("rgb")
    assert member is Colour.RGB
    assert member == "rgb"
    assert str(member) == "rgb"
    assert f"{member}" == "rgb"
    assert f"{member:>6}" == "   rgb"
    assert json.dumps({"m": member}) == '{"m": "rgb"}'
    assert sorted(Colour, key=str) == [Colour.DEPTH, Colour.RGB]
    assert isinstance(member, str)


def test_every_modality_prints_as_its_value() -> None:
    for m in Modality:
        assert str(m) == m.value
        assert f"{m}" == m.value
        assert Modality(m.value) is m
