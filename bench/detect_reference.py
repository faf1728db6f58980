"""Bit-for-bit record of detection: the SHA-256 of the decided content of the centres logs
of a fixed set of simulated logs.

A change to ``detect/`` meant to leave every result as it was (a refactoring) is checked
by running this before and after it: every hash must be identical. The hash covers every
message of the centres log (topic, sequence, log and publish time, serialized
``BallObservation`` bytes: centre, covariance, circle, reason and its detail), the
``ballcal.log`` metadata and the detection summary without its timings, worker count and
output path (an MCAP file's own bytes carry the wall clock, see
``tests/test_detect_determinism.py``). Hashes depend on the numpy / OpenCV / onnxruntime
builds, so they are compared on one machine, not frozen in a test.

Logs (lab4 rig: rgb, mono, ir and depth; ``--frames`` frames each, default 100): seeds 0-2
moderate clutter; seed 3 with the ball on a stick; seed 4 in front of the textured
background; seed 5 high clutter with 3-px depth edge bleeding and the rgb camera
overexposed ×3; seed 6 held by a hand under varying lighting; seed 7 high clutter with
two distractor balls and two occluders. Each is detected with ``auto`` (the shipped
model); seed 0 also with ``hough``. The simulated logs are cached under ``--cache`` (default
``/tmp/ballcal-detect-reference``; delete it to re-simulate).

Usage: ``.venv/bin/python bench/detect_reference.py [--frames 100] [--write FILE]
[--check FILE]``; ``--check`` compares with a file ``--write`` wrote and exits 1 on any
difference.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ballcal import capture
from ballcal.detect import detect_log
from ballcal.schemas import load_rig, open_log

REPO = Path(__file__).resolve().parent.parent

CASES: list[tuple[str, int, dict[str, Any]]] = [
    ("seed0", 0, {}),
    ("seed1", 1, {}),
    ("seed2", 2, {}),
    ("stick", 3, {"holder": "stick"}),
    ("textured", 4, {"background": "textured"}),
    ("bleed", 5, {"clutter": "high", "bleed": True}),
    ("hand", 6, {"holder": "hand", "lighting": "varying"}),
    ("crowded", 7, {"clutter": "high", "distractors": 2, "occluders": 2}),
]
"""(name, seed, scene options) of the simulated logs."""

RUNS: list[tuple[str, str]] = [(name, "auto") for name, _s, _o in CASES] + [("seed0", "hough")]
"""(log, detector) pairs detected."""


def simulate_case(out: Path, seed: int, opts: dict[str, Any], frames: int) -> None:
    """Simulate one reference log (lab4 rig) to ``out``."""
    rig = load_rig(REPO / "rigs" / "lab4.yaml")
    kw = dict(opts)
    faults = None
    if kw.pop("bleed", False):
        faults = capture.FaultSpec(depth_bleed_px={"depth": 3.0}, exposure={"rgb": 3.0})
    capture.simulate(rig, out, frames=frames, seed=seed, faults=faults, **kw)


def content_hash(path: Path) -> str:
    """SHA-256 of what detection decided in a centres log (see the module docstring)."""
    from mcap.reader import make_reader

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for _, ch, m in make_reader(f).iter_messages(log_time_order=False):
            h.update(ch.topic.encode())
            h.update(f"{m.sequence},{m.log_time},{m.publish_time},{len(m.data)}".encode())
            h.update(m.data)
        f.seek(0)
        metadata = {md.name: dict(md.metadata) for md in make_reader(f).iter_metadata()}
    summary = json.loads(metadata["ballcal.detect"]["summary_json"])
    for key in ("elapsed_s", "workers", "output"):
        summary.pop(key, None)
    for sensor in summary["sensors"].values():
        sensor.pop("ms_per_frame", None)
    metadata["ballcal.detect"] = summary
    h.update(json.dumps(metadata, sort_keys=True).encode())
    return h.hexdigest()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=100, help="frames per log (default 100)")
    ap.add_argument(
        "--cache",
        type=Path,
        default=Path("/tmp/ballcal-detect-reference"),
        help="where the simulated logs are kept (default /tmp/ballcal-detect-reference)",
    )
    ap.add_argument("--write", type=Path, default=None, help="write the hashes to FILE (JSON)")
    ap.add_argument("--check", type=Path, default=None, help="compare with FILE (JSON)")
    args = ap.parse_args(argv)
    cache = args.cache / f"f{args.frames}"
    cache.mkdir(parents=True, exist_ok=True)
    for name, seed, opts in CASES:
        log = cache / f"{name}.mcap"
        if not log.exists():
            tmp = log.with_suffix(".tmp.mcap")
            simulate_case(tmp, seed, opts, args.frames)
            tmp.rename(log)
    hashes: dict[str, str] = {}
    t0 = time.perf_counter()
    print(
        f"{'log':<10} {'detector':<8} {'sha256 of the decided content':<64} "
        f"{'detected':>9} {'s':>5}"
    )
    for name, det in RUNS:
        t1 = time.perf_counter()
        out = cache / f"{name}.{det}.centres.mcap"
        detect_log(cache / f"{name}.mcap", out, detector=det, workers=1)
        key = f"{name}/{det}"
        hashes[key] = content_hash(out)
        summary = json.loads(
            open_log(out).metadata["ballcal.detect"]["summary_json"]
        )  # what the hash covers, in numbers
        n = sum(v["frames"] for v in summary["sensors"].values())
        found = sum(v["detections"] for v in summary["sensors"].values())
        print(
            f"{name:<10} {det:<8} {hashes[key]:<64} {found:>4d}/{n:<4d} "
            f"{time.perf_counter() - t1:>5.1f}"
        )
    print(f"({time.perf_counter() - t0:.0f} s)")
    if args.write is not None:
        args.write.write_text(json.dumps(hashes, indent=1) + "\n", encoding="utf-8")
    if args.check is not None:
        ref = json.loads(args.check.read_text(encoding="utf-8"))
        differ = [k for k in ref if ref[k] != hashes.get(k)] + [k for k in hashes if k not in ref]
        if differ:
            print(f"DIFFERENT: {', '.join(differ)}")
            return 1
        print(f"identical: all {len(ref)} centres logs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
