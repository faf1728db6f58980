"""Fuzzing damaged logs: every mutation kind × seeds on a capture log and a centres log.

A small lab4 log is simulated (and detected) once, then damaged (``tests/fuzzing.py``:
truncation at a random byte, 1-8 flipped bits, a zeroed 4 KiB block, two swapped 4 KiB
blocks) and handed to the commands a user runs on it, in process: ``info`` and ``detect``
for the capture log, ``info`` and ``calibrate`` for the centres log. Prints one row per
log kind × command × mutation: cases tried, clean errors (one line, non-zero exit),
recovered (exit 0), crashes (an exception escaped; must be 0) and silent wrong results (a
calibration that moved a sensor by > 5σ from the clean log's with no damage warning; must be
0), and then the first few crash / silent-wrong details.

    .venv/bin/python bench/fuzz.py [--seeds 25] [--frames 12]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from tests.fuzzing import MUTATIONS, OUTCOMES, CaseResult, fuzz_file, run_cli  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=25, help="cases per mutation kind (default 25)")
    ap.add_argument("--frames", type=int, default=12, help="frames of the clean log (default 12)")
    args = ap.parse_args()
    from ballcal.capture import simulate
    from ballcal.replay.presets import resolve_rig
    from ballcal.schemas import load_rig

    with tempfile.TemporaryDirectory(prefix="ballcal-fuzz-") as tmp:
        d = Path(tmp)
        log = d / "clean.mcap"
        simulate(load_rig(resolve_rig("lab4")), log, frames=args.frames, seed=1, clutter="none")
        centres = d / "clean.centres.mcap"
        clean_json = d / "clean.calib.json"
        for argv in (
            ["detect", str(log), "-o", str(centres), "--quiet"],
            ["calibrate", str(centres), "-o", str(clean_json), "--quiet"],
        ):
            code, _, err = run_cli(argv)
            if code != 0:
                raise SystemExit(f"clean run failed: {' '.join(argv)}: {err}")
        capture_cmds = {
            "info": lambda f, w: ["info", str(f)],
            "detect": lambda f, w: ["detect", str(f), "-o", str(w / "c.centres.mcap"), "--quiet"],
        }
        centres_cmds = {
            "info": lambda f, w: ["info", str(f)],
            "calibrate": lambda f, w: ["calibrate", str(f), "-o", str(w / "out.json"), "--quiet"],
        }
        results: list[tuple[str, CaseResult]] = []
        for label, clean, cmds, ref in (
            ("capture", log, capture_cmds, None),
            ("centres", centres, centres_cmds, clean_json),
        ):
            for kind in MUTATIONS:
                for seed in range(args.seeds):
                    work = d / f"{label}-{kind}-{seed}"
                    for r in fuzz_file(clean, cmds, kind, seed, work, ref):
                        results.append((label, r))
        print(f"fuzz: lab4, {args.frames} frames, {args.seeds} seeds per mutation kind")
        head = f"{'log':<8} {'command':<10} {'mutation':<12} {'tried':>5}"
        print(head + "".join(f" {o:>12}" for o in OUTCOMES))
        rows: Counter[tuple[str, str, str, str]] = Counter()
        for label, r in results:
            rows[(label, r.command, r.kind, r.outcome)] += 1
        keys = sorted({(label, r.command, r.kind) for label, r in results})
        for label, cmd, kind in keys:
            n = sum(rows[(label, cmd, kind, o)] for o in OUTCOMES)
            line = f"{label:<8} {cmd:<10} {kind:<12} {n:>5}"
            print(line + "".join(f" {rows[(label, cmd, kind, o)]:>12}" for o in OUTCOMES))
        total = Counter(r.outcome for _, r in results)
        print(
            f"{'all':<8} {'':<10} {'':<12} {len(results):>5}"
            + "".join(f" {total[o]:>12}" for o in OUTCOMES)
        )
        bad = [(label, r) for label, r in results if r.outcome in ("crash", "silent-wrong")]
        for label, r in bad[:15]:
            print(f"  {r.outcome}: {label} {r.command} {r.kind} seed {r.seed}: {r.detail}")


if __name__ == "__main__":
    main()
