"""``ballcal batch`` throughput: 2 workers against 1, on the local engine and on Ray.

Simulates ``--logs`` small lab4 logs and warms this process up on one of them (untimed),
then runs the whole batch four times (``--repeat`` rounds, best wall time kept) into fresh
output folders: ``--engine local`` with 1 worker (in this process: the sequential
baseline) and 2 workers (a process pool), and ``--engine ray`` on a local Ray with 1 and
2 CPUs (started before the clock, its start-up reported apart). Prints wall time, logs/s,
the speed-up of 2 workers over 1 on each engine, the wall time of a second run into the
same folder (every stage reused: what is left is the per-log cost of the engine, the
digest check and the result files), Ray's overhead per log (Ray with 1 CPU against the
local engine with 1 worker, divided by the logs; from the fresh runs and from the re-runs)
and whether every run gave the same calibrations as the baseline. ``task_s/log`` is the
wall time one log spends inside its task (from its ``result.json``): when it grows with
the workers, the workers are waiting for CPU (other load on the machine), not for the engine.

    python bench/batch_scaling.py                  # 20 logs of 20 frames
    python bench/batch_scaling.py --logs 8 --frames 30 --json
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parent.parent


def simulate_logs(folder: Path, n: int, frames: int) -> None:
    from ballcal.capture import simulate
    from ballcal.schemas import load_rig

    rig = load_rig(REPO / "rigs" / "lab4.yaml")
    for i in range(n):
        simulate(rig, folder / f"log{i:03d}.mcap", frames=frames, seed=i)


def poses(results: list[dict[str, Any]]) -> list[Any]:
    return [
        (Path(r["log"]).name, r["status"], [s["parent_from_child"] for s in r["sensors"]])
        for r in results
    ]


def task_seconds(out: Path) -> float:
    """Sum over the logs of the wall time spent inside each log's task (``result.json``)."""
    return sum(json.loads(p.read_text())["seconds"] for p in out.glob("runs/*/result.json"))


def run(
    engine: str, workers: int, logs: Path, out: Path
) -> tuple[float, float, float, float, list[Any]]:
    """(wall s, summed per-log task s, wall s of the re-run with every stage reused, Ray
    start-up s, calibrations) of one batch."""
    from ballcal.replay.batch import collect_items, run_batch
    from ballcal.replay.pipeline import RunOptions

    start_s = 0.0
    if engine == "ray":
        import ray

        t0 = time.monotonic()
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        start_s = time.monotonic() - t0
    try:
        items = collect_items([logs])
        t0 = time.monotonic()
        summary = run_batch(items, RunOptions(), out, engine=engine, workers=workers, quiet=True)
        wall = time.monotonic() - t0
        busy = task_seconds(out)
        t0 = time.monotonic()
        again = run_batch(items, RunOptions(), out, engine=engine, workers=workers, quiet=True)
        rerun = time.monotonic() - t0
        if any(r["stages"].get("detect") != "reused" for r in again.results):
            raise SystemExit(f"{engine}: the re-run did not reuse every stage")
    finally:
        if engine == "ray":
            ray.shutdown()
    return wall, busy, rerun, start_s, poses(summary.results)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=20, help="logs in the batch (default 20)")
    parser.add_argument("--frames", type=int, default=20, help="frames per log (default 20)")
    parser.add_argument(
        "--repeat", type=int, default=1, help="rounds; the best wall time is kept (default 1)"
    )
    parser.add_argument("--json", action="store_true", help="print JSON")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="ballcal-batch-bench-") as tmp:
        root = Path(tmp)
        logs = root / "logs"
        logs.mkdir()
        simulate_logs(logs, args.logs, args.frames)
        warm = root / "warm"
        warm.mkdir()
        os.link(logs / "log000.mcap", warm / "log000.mcap")
        run("local", 1, warm, root / "out-warm")  # imports, model, page cache
        configs = (("local", 1), ("local", 2), ("ray", 1), ("ray", 2))
        best: dict[tuple[str, int], tuple[float, float, float]] = {}
        best_rerun: dict[tuple[str, int], float] = {}
        same: dict[tuple[str, int], bool] = {}
        baseline: list[Any] | None = None
        for rnd in range(args.repeat):
            for engine, workers in configs:
                out = root / f"out-{engine}-{workers}-{rnd}"
                wall, busy, rerun, start_s, got = run(engine, workers, logs, out)
                baseline = got if baseline is None else baseline
                key = (engine, workers)
                same[key] = same.get(key, True) and got == baseline
                if key not in best or wall < best[key][0]:
                    best[key] = (wall, start_s, busy)
                best_rerun[key] = min(rerun, best_rerun.get(key, rerun))
        rows: list[dict[str, Any]] = [
            {
                "engine": engine,
                "workers": workers,
                "wall_s": round(best[(engine, workers)][0], 2),
                "logs_per_s": round(args.logs / best[(engine, workers)][0], 3),
                "s_per_log_in_task": round(best[(engine, workers)][2] / args.logs, 2),
                "rerun_s": round(best_rerun[(engine, workers)], 2),
                "ray_start_s": round(best[(engine, workers)][1], 2) if engine == "ray" else None,
                "same_calibrations": same[(engine, workers)],
            }
            for engine, workers in configs
        ]
    by = {(r["engine"], r["workers"]): r["wall_s"] for r in rows}
    for r in rows:
        r["speedup_vs_1_worker"] = round(by[(r["engine"], 1)] / r["wall_s"], 2)
    rerun = {(r["engine"], r["workers"]): r["rerun_s"] for r in rows}
    overhead = (by[("ray", 1)] - by[("local", 1)]) / args.logs
    overhead_cached = (rerun[("ray", 1)] - rerun[("local", 1)]) / args.logs
    doc = {
        "logs": args.logs,
        "frames": args.frames,
        "cpus": len(os.sched_getaffinity(0)),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "repeat": args.repeat,
        "rows": rows,
        "ray_overhead_per_log_s": round(overhead, 3),
        "ray_overhead_per_log_cached_s": round(overhead_cached, 3),
    }
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    print(
        f"ballcal batch: {args.logs} lab4 logs x {args.frames} frames, {doc['cpus']} CPUs, "
        f"load average {doc['load_average_1min']} at the end, best of {args.repeat}"
    )
    print(
        f"{'engine':<8}{'workers':>8}{'wall_s':>9}{'logs/s':>9}{'x vs 1':>8}"
        f"{'task_s/log':>11}{'rerun_s':>9}{'ray_init_s':>12}  same"
    )
    for r in rows:
        init = "-" if r["ray_start_s"] is None else f"{r['ray_start_s']:.2f}"
        print(
            f"{r['engine']:<8}{r['workers']:>8}{r['wall_s']:>9.2f}{r['logs_per_s']:>9.3f}"
            f"{r['speedup_vs_1_worker']:>8.2f}{r['s_per_log_in_task']:>11.2f}"
            f"{r['rerun_s']:>9.2f}{init:>12}  " + ("yes" if r["same_calibrations"] else "NO")
        )
    print(
        f"Ray overhead per log (ray 1 CPU vs local 1 worker): {overhead:.3f} s fresh, "
        f"{overhead_cached:.3f} s when every stage is reused"
    )
    return 0 if all(r["same_calibrations"] for r in rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
