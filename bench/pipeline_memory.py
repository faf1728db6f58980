"""Pipeline memory and throughput on long logs: peak RSS and frames/s per stage.

Each stage runs as its own ``ballcal`` subprocess (``simulate``, ``detect``,
``calibrate``), so its peak resident set size is measured alone (``wait4``).
The claim under test: peak RSS does not grow with log length (streaming I/O
with bounded memory). The rig is ``lab4`` with every camera scaled down by
``--scale`` (default 0.5) so a 20k-frame log simulates in minutes here.

    python bench/pipeline_memory.py                 # 2,000 and 20,000 frames
    python bench/pipeline_memory.py --frames 500 2000 --json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent
BALLCAL = [sys.executable, "-m", "replay"]


def scaled_rig(scale: float, out: Path) -> Path:
    """lab4 with intrinsics and resolution scaled by ``scale``."""
    import yaml

    doc = yaml.safe_load((REPO / "rigs" / "lab4.yaml").read_text())
    for s in doc["sensors"]:
        s["resolution"] = [max(16, round(v * scale)) for v in s["resolution"]]
        k = s["camera_matrix"]
        for r in range(2):
            for c in range(3):
                k[r][c] = k[r][c] * scale
    out.write_text(yaml.safe_dump(doc))
    return out


def run_stage(args: list[str]) -> tuple[float, float]:
    """(wall seconds, peak RSS MiB) of one ballcal subprocess."""
    t0 = time.monotonic()
    proc = subprocess.Popen([*BALLCAL, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.monotonic() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        err = proc.stderr.read().decode() if proc.stderr else ""
        raise SystemExit(f"ballcal {' '.join(args)} failed: {err}")
    return wall, usage.ru_maxrss / 1024.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, nargs="+", default=[2000, 20000])
    parser.add_argument("--scale", type=float, default=0.5)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    rows: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as tmp:
        rig = scaled_rig(args.scale, Path(tmp) / "rig.yaml")
        for n in args.frames:
            log = Path(tmp) / f"log{n}.mcap"
            centres = Path(tmp) / f"log{n}.centres.mcap"
            calib = Path(tmp) / f"log{n}.calib.yaml"
            stages = {
                "simulate": ["simulate", str(rig), "-o", str(log), "--frames", str(n), "--quiet"],
                "detect": ["detect", str(log), "-o", str(centres), "--quiet"],
                "calibrate": ["calibrate", str(centres), "-o", str(calib), "--quiet"],
            }
            for stage, argv in stages.items():
                wall, rss = run_stage(argv)
                rows.append({"frames": n, "stage": stage, "wall_s": wall, "peak_rss_mib": rss})
            size = log.stat().st_size / 2**20
            for r in rows[-3:]:
                r["log_mib"] = size
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    head = f"{'frames':>7} {'stage':<10} {'wall s':>8} {'instants/s':>10}"
    print(f"{head} {'peak RSS MiB':>13} {'log MiB':>8}")
    base: dict[str, float] = {}
    for r in rows:
        base.setdefault(r["stage"], r["peak_rss_mib"])
        fps = r["frames"] / r["wall_s"]
        ratio = r["peak_rss_mib"] / base[r["stage"]]
        print(
            f"{r['frames']:>7} {r['stage']:<10} {r['wall_s']:>8.1f} {fps:>10.1f} "
            f"{r['peak_rss_mib']:>8.0f} (x{ratio:.2f}) {r['log_mib']:>8.1f}"
        )
    print("(instants: simulated time steps, one frame per sensor each; x ratio: peak RSS")
    print(" relative to the shortest log, same stage)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
