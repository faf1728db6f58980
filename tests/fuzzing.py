"""Damaged-log fuzzing shared by ``tests/test_fuzz.py`` (a bounded number of cases in
``make test``) and ``bench/fuzz.py`` (a longer run that prints a table).

A case is one mutation of a clean log (seeded: the same ``(kind, seed)`` gives the same
bytes) fed to the commands a user runs on it, in process, through
:func:`ballcal.replay.cli.main`. Outcomes:

* ``clean-error``: exit code 1 or 2 with a one-line ``error:`` message (no traceback);
* ``recovered``: exit code 0;
* ``crash``: an exception escaped ``main`` (a traceback for the user);
* ``silent-wrong``: a calibration from the damaged log moved a sensor by more than 5× its
  reported 1σ (and more than 1 mm / 0.02°) from the clean log's calibration, and none of
  its warnings says the input was damaged or truncated.
"""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MUTATIONS: tuple[str, ...] = ("truncate", "flip", "zero-block", "swap-blocks")
"""Mutation kinds: cut the file at a random byte; flip 1-8 random bytes; zero a 4 KiB block;
swap two 4 KiB blocks (records out of place)."""

OUTCOMES: tuple[str, ...] = ("clean-error", "recovered", "crash", "silent-wrong")

DAMAGE_WORDS = ("truncated", "damaged", "corrupt", "lost", "skipped")


def mutate(data: bytes, kind: str, seed: int) -> bytes:
    """``data`` damaged by mutation ``kind`` (see :data:`MUTATIONS`), seeded. The 8-byte
    leading magic is kept for all but ``truncate`` and ``flip``, so that most cases get past
    the magic check and exercise the reader."""
    rng = np.random.default_rng([seed, MUTATIONS.index(kind)])
    b = bytearray(data)
    n = len(b)
    if kind == "truncate":
        return bytes(b[: int(rng.integers(0, n))])
    if kind == "flip":
        for _ in range(int(rng.integers(1, 9))):
            i = int(rng.integers(0, n))
            b[i] ^= 1 << int(rng.integers(0, 8))
        return bytes(b)
    if kind == "zero-block":
        i = int(rng.integers(8, max(9, n - 4096)))
        b[i : i + 4096] = bytes(min(4096, n - i))
        return bytes(b)
    if kind == "swap-blocks":
        if n < 8 + 3 * 4096:
            return bytes(b)
        i, j = sorted(int(x) for x in rng.choice((n - 8 - 4096) // 4096, 2, replace=False))
        i, j = 8 + 4096 * i, 8 + 4096 * j
        bi, bj = bytes(b[i : i + 4096]), bytes(b[j : j + 4096])
        b[i : i + 4096], b[j : j + 4096] = bj, bi
        return bytes(b)
    raise ValueError(f"unknown mutation {kind!r}")


@dataclass(frozen=True)
class CaseResult:
    """One command on one damaged file."""

    command: str
    kind: str
    seed: int
    outcome: str
    detail: str


def run_cli(argv: list[str]) -> tuple[int | None, str, str]:
    """``main(argv)`` in process: (exit code or None when an exception escaped, stdout,
    stderr or the exception's description)."""
    from ballcal.replay.cli import main

    out, err = io.StringIO(), io.StringIO()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(argv)
    except SystemExit as exc:  # argparse
        return int(exc.code or 0), out.getvalue(), err.getvalue()
    except Exception as exc:
        return None, out.getvalue(), f"{type(exc).__name__}: {exc}"
    return code, out.getvalue(), err.getvalue()


def classify(code: int | None, stderr: str) -> tuple[str, str]:
    """Outcome and a short detail of one command's result."""
    if code is None:
        return "crash", stderr.strip().splitlines()[-1] if stderr.strip() else "exception"
    if code == 0:
        return "recovered", ""
    lines = [ln for ln in stderr.strip().splitlines() if "error:" in ln]
    if "Traceback" in stderr or not lines:
        return "crash", stderr.strip()[-200:]
    return "clean-error", lines[-1][:200]


def _poses(calib_json: Path) -> dict[str, tuple[np.ndarray, float, float]]:
    """sensor -> (4x4 final pose, 1σ translation m, 1σ rotation rad) from a calibration JSON."""
    doc = json.loads(calib_json.read_text())
    out: dict[str, tuple[np.ndarray, float, float]] = {}
    for s in doc.get("sensors", []):
        name, m = s.get("sensor"), s.get("parent_from_child")
        if name is None or m is None:
            continue
        unc = s.get("uncertainty") or {}
        t_sig = float(np.linalg.norm(unc.get("t_sigma_mm", [0.0, 0.0, 0.0]))) / 1e3
        r_sig = float(np.radians(np.linalg.norm(unc.get("rpy_sigma_deg", [0.0, 0.0, 0.0]))))
        out[name] = (np.asarray(m, dtype=np.float64), t_sig, r_sig)
    return out


def moved_silently(clean_json: Path, damaged_json: Path) -> str:
    """Empty when the damaged calibration agrees with the clean one (each sensor within
    5× its reported 1σ, or within 1 mm / 0.02°) or carries a damage warning; otherwise
    a description of the worst move."""
    doc = json.loads(damaged_json.read_text())
    warnings = " ".join(str(w) for w in doc.get("warnings", [])).lower()
    if any(w in warnings for w in DAMAGE_WORDS):
        return ""
    clean, damaged = _poses(clean_json), _poses(damaged_json)
    for name, (m, t_sig, r_sig) in damaged.items():
        if name not in clean:
            continue
        c = clean[name][0]
        dt = float(np.linalg.norm(m[:3, 3] - c[:3, 3]))
        cos = (np.trace(m[:3, :3] @ c[:3, :3].T) - 1.0) / 2.0
        dr = float(np.arccos(np.clip(cos, -1.0, 1.0)))
        t_lim = max(5.0 * max(t_sig, clean[name][1]), 1e-3)
        r_lim = max(5.0 * max(r_sig, clean[name][2]), np.radians(0.02))
        if dt > t_lim or dr > r_lim:
            return f"{name} moved {dt * 1e3:.1f} mm / {np.degrees(dr):.3f} deg, no warning"
    return ""


def fuzz_file(
    clean: Path,
    commands: dict[str, Callable[[Path, Path], list[str]]],
    kind: str,
    seed: int,
    work: Path,
    clean_calib_json: Path | None = None,
) -> list[CaseResult]:
    """Run every command of ``commands`` (name -> argv builder from (damaged file, work
    dir)) on ``clean`` damaged by ``(kind, seed)``. A ``calibrate`` command's JSON output
    (``work/out.json``) is compared with ``clean_calib_json`` for silent moves."""
    work.mkdir(parents=True, exist_ok=True)
    damaged = work / f"damaged-{kind}-{seed}{clean.suffix}"
    damaged.write_bytes(mutate(clean.read_bytes(), kind, seed))
    results = []
    for name, build in commands.items():
        out_json = work / "out.json"
        out_json.unlink(missing_ok=True)
        code, _, err = run_cli(build(damaged, work))
        outcome, detail = classify(code, err)
        if outcome == "recovered" and clean_calib_json is not None and out_json.exists():
            moved = moved_silently(clean_calib_json, out_json)
            if moved:
                outcome, detail = "silent-wrong", moved
        results.append(CaseResult(name, kind, seed, outcome, detail))
    return results


ODD_VALUES: list[object] = [
    None,
    0,
    -1,
    1e308,
    -1e308,
    2**70,
    float("nan"),
    "x",
    "",
    [],
    {},
    True,
    0.5,
    1e-9,
]
"""Values a mutated rig file gets in place of one of its values."""


def rig_leaves(node: object, path: tuple[object, ...] = ()) -> list[tuple[object, ...]]:
    """Every key path of a parsed YAML document (mappings, lists and their scalars)."""
    if isinstance(node, dict):
        return [p for k, v in node.items() for p in rig_leaves(v, (*path, k))] + [path]
    if isinstance(node, list):
        return [p for i, v in enumerate(node) for p in rig_leaves(v, (*path, i))] + [path]
    return [path]
