"""``ballcal batch`` throughput: 2 workers against 1, on the local engine and on Ray.

Simulates ``--logs`` small lab4 logs and warms this process up on one of them (untimed),
then runs the whole batch four times (``--repeat`` rounds, best wall time kept) into fresh
output folders: ``--engine local`` with 1 worker (in this process: the sequential
baseline) and 2 workers (a process pool), and ``--engine ray`` on a local Ray with 1 and
2 CPUs. Each engine is started before the clock and its start-up reported apart
(``init_s``: ``ray.init`` of a local Ray; the local pool's forkserver, which imports the
workers' modules once, :func:`replay.batch.start_local_engine`), as the warm-up run
starts the baseline's process. Prints wall time, logs/s,
the speed-up of 2 workers over 1 on each engine, the wall time of a second run into the
same folder (every stage reused: what is left is the per-log cost of the engine, the
digest check and the result files), Ray's overhead per log (Ray with 1 CPU against the
local engine with 1 worker, divided by the logs; from the fresh runs and from the re-runs)
and whether every run gave the same calibrations as the baseline. ``task_s/log`` is the
wall time one log spends inside its task (from its ``result.json``) and ``cpu_s/log`` the
CPU time of that task: when the task time grows with the workers while the CPU time
does not, the workers are waiting for a core (other load on the machine), not for the
engine. The load average is printed before and after.

``--threads`` adds a table of the thread limits: the logs run in a process pool of 1 and of
2 workers (forkserver, as ``--engine local``) with the batch's limits (one BLAS/OpenMP
thread per log through ``threadpoolctl``, ``cv2.setNumThreads(1)``, onnxruntime with one
intra- and inter-op thread) and with each library's defaults, printing the CPU seconds per
log (alone and beside a second worker), the OS threads of a worker process, the CPU
seconds its threads other than the main one used (all workers, whole run) and the
speed-up of 2 workers over 1.

``--long-frames N`` adds a second table: one log of N frames detected in time shards of
``--shard-s`` seconds (``ballcal batch --shard-s``) with 1 and 2 workers on both engines,
and with ``--shard-s auto`` on 2 workers (2 shards from 1024 camera images on: about
270 frames of lab4's four cameras), against the same log in one task, and whether every
centres log is the same file, byte for byte, as the one-task run's; and the CPU time of
planning the shards from the MCAP message index against planning them by reading the
camera messages (the same plan).

    python bench/batch_scaling.py                  # 20 logs of 20 frames
    python bench/batch_scaling.py --logs 8 --frames 30 --json
    python bench/batch_scaling.py --logs 20 --long-frames 300 --shard-s 1
    python bench/batch_scaling.py --logs 8 --threads
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import tempfile
import time
from pathlib import Path
from typing import Any, Literal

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


def task_seconds(out: Path, key: str = "seconds") -> float:
    """Sum over the logs of the wall (or ``cpu_s``: CPU) time spent inside each log's
    task (``result.json``)."""
    return float(sum(json.loads(p.read_text())[key] for p in out.glob("runs/*/result.json")))


def run(
    engine: str, workers: int, logs: Path, out: Path
) -> tuple[float, float, float, float, list[Any], float]:
    """(wall s, summed per-log task s, wall s of the re-run with every stage reused, Ray
    start-up s, calibrations, summed per-log task CPU s) of one batch."""
    from ballcal.replay.batch import collect_items, run_batch
    from ballcal.replay.pipeline import RunOptions

    start_s = 0.0
    if engine == "ray":
        import ray

        t0 = time.monotonic()
        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        start_s = time.monotonic() - t0
    elif workers > 1:
        from ballcal.replay.batch import start_local_engine

        t0 = time.monotonic()
        start_local_engine()  # once per process: 0 s in later rounds
        start_s = time.monotonic() - t0
    try:
        items = collect_items([logs])
        t0 = time.monotonic()
        summary = run_batch(items, RunOptions(), out, engine=engine, workers=workers, quiet=True)
        wall = time.monotonic() - t0
        busy = task_seconds(out)
        cpu = task_seconds(out, "cpu_s")
        t0 = time.monotonic()
        again = run_batch(items, RunOptions(), out, engine=engine, workers=workers, quiet=True)
        rerun = time.monotonic() - t0
        if any(r["stages"].get("detect") != "reused" for r in again.results):
            raise SystemExit(f"{engine}: the re-run did not reuse every stage")
    finally:
        if engine == "ray":
            ray.shutdown()
    return wall, busy, rerun, start_s, poses(summary.results), cpu


def run_long(
    engine: str, workers: int, log: Path, out: Path, shard_s: float | Literal["auto"] | None
) -> tuple[float, bytes, int]:
    """(wall s, centres log bytes, shards merged) of one long log through ``run_batch``."""
    from ballcal.replay.batch import collect_items, run_batch
    from ballcal.replay.pipeline import RunOptions

    if engine == "ray":
        import ray

        ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
    try:
        t0 = time.monotonic()
        summary = run_batch(
            collect_items([log]),
            RunOptions(),
            out,
            engine=engine,
            workers=workers,
            quiet=True,
            shard_s=shard_s,
        )
        wall = time.monotonic() - t0
    finally:
        if engine == "ray":
            ray.shutdown()
    [rec] = summary.results
    if rec["status"] != "ok":
        raise SystemExit(f"{engine} {workers}: {rec['error']}")
    task = json.loads((out / "runs" / rec["id"] / "result.json").read_text())
    return wall, Path(rec["outputs"]["centres"]).read_bytes(), int(task["shards"])


def _default_threads() -> None:
    """In a pool worker: undo the batch's per-library thread limits for this process
    (each library keeps its default thread count)."""
    import cv2
    import onnxruntime as ort

    import ballcal.replay.batch as batch

    setattr(batch, "_one_thread_per_log", contextlib.nullcontext)  # noqa: B010
    setattr(cv2, "setNumThreads", lambda nthreads: None)  # noqa: B010 - detect.log sets 1

    class Options(ort.SessionOptions):  # type: ignore[misc]
        def __setattr__(self, name: str, value: Any) -> None:
            if name not in ("intra_op_num_threads", "inter_op_num_threads"):
                super().__setattr__(name, value)

    setattr(ort, "SessionOptions", Options)  # noqa: B010 - detect.onnx_model sets 1


def _other_threads_cpu_s() -> float:
    """CPU seconds used so far by the threads of this process other than the main one."""
    tick = os.sysconf("SC_CLK_TCK")
    total = 0
    for tid in os.listdir("/proc/self/task"):
        if int(tid) == os.getpid():
            continue
        with contextlib.suppress(OSError):
            fields = Path(f"/proc/self/task/{tid}/stat").read_text().rsplit(")", 1)[1].split()
            total += int(fields[11]) + int(fields[12])  # utime, stime
    return total / tick


def _thread_task(args: tuple[str, str, bool]) -> tuple[float, int, int, float]:
    """One log in a pool worker: (its task's CPU s, OS threads of the worker process at
    the end, worker pid, CPU s of the worker's other threads so far)."""
    from dataclasses import replace

    from ballcal.replay.batch import make_item, process_item
    from ballcal.replay.pipeline import RunOptions

    log, out, limited = args
    if not limited:
        _default_threads()
    opts = replace(RunOptions(), workers=1, quiet=True, out_dir=None)
    rec = process_item(make_item(Path(log)), opts, Path(out))
    if rec["status"] != "ok":
        raise SystemExit(f"{log}: {rec['error']}")
    threads = len(os.listdir("/proc/self/task"))
    return float(rec["cpu_s"]), threads, os.getpid(), _other_threads_cpu_s()


def threads_table(logs: Path, root: Path) -> list[dict[str, Any]]:
    """The ``--threads`` table: limits on and off, a pool of 1 and of 2 workers."""
    from concurrent.futures import ProcessPoolExecutor

    from ballcal.replay.batch import _local_context

    paths = sorted(logs.glob("*.mcap"))
    rows: list[dict[str, Any]] = []
    for limited in (True, False):
        for workers in (1, 2):
            out = root / f"threads-{int(limited)}-{workers}"
            tasks = [(str(p), str(out), limited) for p in paths]
            t0 = time.monotonic()
            # a fresh pool per row: the limits, once set in a worker, stay set
            with ProcessPoolExecutor(workers, mp_context=_local_context()) as pool:
                got = list(pool.map(_thread_task, tasks))
            wall = time.monotonic() - t0
            rows.append(
                {
                    "limits": "one thread" if limited else "defaults",
                    "workers": workers,
                    "wall_s": round(wall, 2),
                    "cpu_s_per_log": round(sum(g[0] for g in got) / len(got), 3),
                    "threads_per_worker": max(g[1] for g in got),
                    "worker_processes": len({g[2] for g in got}),
                    # the threads other than the main one, over each worker's life
                    "other_threads_cpu_s": round(
                        sum(max(g[3] for g in got if g[2] == pid) for pid in {g[2] for g in got}),
                        2,
                    ),
                }
            )
    by = {(r["limits"], r["workers"]): r["wall_s"] for r in rows}
    for r in rows:
        r["speedup_vs_1_worker"] = round(by[(r["limits"], 1)] / r["wall_s"], 2)
    return rows


def long_table(root: Path, frames: int, shard_s: float) -> dict[str, Any]:
    """The second table (``--long-frames``)."""
    from ballcal.capture import simulate
    from ballcal.detect.shards import plan_shards
    from ballcal.schemas import load_rig

    log = root / "long" / "long.mcap"
    log.parent.mkdir()
    simulate(load_rig(REPO / "rigs" / "lab4.yaml"), log, frames=frames, seed=1)
    import ballcal.detect.shards as shards_mod

    cpu0 = time.process_time()
    plan = plan_shards(log, shard_s)  # from the MCAP message index
    plan_s = time.process_time() - cpu0
    index = shards_mod.indexed_stamps
    setattr(shards_mod, "indexed_stamps", lambda *a: None)  # noqa: B010 - read the messages
    try:
        cpu0 = time.process_time()
        same_plan = plan_shards(log, shard_s) == plan
        plan_read_s = time.process_time() - cpu0
    finally:
        setattr(shards_mod, "indexed_stamps", index)  # noqa: B010
    n_shards = len(plan)
    base_wall, truth, _ = run_long("local", 1, log, root / "long-base", None)
    rows: list[dict[str, Any]] = [
        {"engine": "local", "workers": 1, "shard_s": None, "wall_s": round(base_wall, 2)}
    ]
    runs: list[tuple[str, int, float | Literal["auto"]]] = [
        (e, w, shard_s) for e in ("local", "ray") for w in (1, 2)
    ]
    runs += [("local", 2, "auto"), ("ray", 2, "auto")]
    for engine, workers, length in runs:
        out = root / f"long-{engine}-{workers}-{length}"
        wall, data, merged = run_long(engine, workers, log, out, length)
        rows.append(
            {
                "engine": engine,
                "workers": workers,
                "shard_s": length,
                "shards": merged,
                "wall_s": round(wall, 2),
                "same_bytes": data == truth,
            }
        )
    for r in rows:
        r["speedup_vs_one_task"] = round(base_wall / r["wall_s"], 2)
    return {
        "frames": frames,
        "shards": n_shards,
        "plan_cpu_s": round(plan_s, 4),
        "plan_by_reading_cpu_s": round(plan_read_s, 4),
        "same_plan": same_plan,
        "rows": rows,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--logs", type=int, default=20, help="logs in the batch (default 20)")
    parser.add_argument("--frames", type=int, default=20, help="frames per log (default 20)")
    parser.add_argument(
        "--repeat", type=int, default=1, help="rounds; the best wall time is kept (default 1)"
    )
    parser.add_argument(
        "--long-frames",
        type=int,
        default=0,
        help="also one log of this many frames in time shards (default 0: not run)",
    )
    parser.add_argument(
        "--shard-s", type=float, default=1.0, help="shard length for --long-frames (default 1)"
    )
    parser.add_argument(
        "--threads",
        action="store_true",
        help="also the table of the thread limits (pool of 1 and 2, limits on and off)",
    )
    parser.add_argument("--json", action="store_true", help="print JSON")
    args = parser.parse_args()
    load_before = round(os.getloadavg()[0], 2)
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
        best: dict[tuple[str, int], tuple[float, float, float, float]] = {}
        best_rerun: dict[tuple[str, int], float] = {}
        same: dict[tuple[str, int], bool] = {}
        baseline: list[Any] | None = None
        for rnd in range(args.repeat):
            for engine, workers in configs:
                out = root / f"out-{engine}-{workers}-{rnd}"
                wall, busy, rerun, start_s, got, cpu = run(engine, workers, logs, out)
                baseline = got if baseline is None else baseline
                key = (engine, workers)
                same[key] = same.get(key, True) and got == baseline
                if key not in best or wall < best[key][0]:
                    best[key] = (wall, start_s, busy, cpu)
                best_rerun[key] = min(rerun, best_rerun.get(key, rerun))
        rows: list[dict[str, Any]] = [
            {
                "engine": engine,
                "workers": workers,
                "wall_s": round(best[(engine, workers)][0], 2),
                "logs_per_s": round(args.logs / best[(engine, workers)][0], 3),
                "s_per_log_in_task": round(best[(engine, workers)][2] / args.logs, 2),
                "cpu_s_per_log": round(best[(engine, workers)][3] / args.logs, 2),
                "rerun_s": round(best_rerun[(engine, workers)], 2),
                "init_s": round(best[(engine, workers)][1], 2)
                if (engine, workers) != ("local", 1)
                else None,
                "same_calibrations": same[(engine, workers)],
            }
            for engine, workers in configs
        ]
        long = long_table(root, args.long_frames, args.shard_s) if args.long_frames else None
        threads = threads_table(logs, root) if args.threads else None
    by = {(r["engine"], r["workers"]): r["wall_s"] for r in rows}
    for r in rows:
        r["speedup_vs_1_worker"] = round(by[(r["engine"], 1)] / r["wall_s"], 2)
    reruns = {(r["engine"], r["workers"]): r["rerun_s"] for r in rows}
    overhead = (by[("ray", 1)] - by[("local", 1)]) / args.logs
    overhead_cached = (reruns[("ray", 1)] - reruns[("local", 1)]) / args.logs
    doc = {
        "logs": args.logs,
        "frames": args.frames,
        "cpus": len(os.sched_getaffinity(0)),
        "load_average_1min_before": load_before,
        "load_average_1min": round(os.getloadavg()[0], 2),
        "repeat": args.repeat,
        "rows": rows,
        "ray_overhead_per_log_s": round(overhead, 3),
        "ray_overhead_per_log_cached_s": round(overhead_cached, 3),
        "long_log": long,
        "threads": threads,
    }
    if args.json:
        print(json.dumps(doc, indent=2))
        return 0
    print(
        f"ballcal batch: {args.logs} lab4 logs x {args.frames} frames, {doc['cpus']} CPUs, "
        f"load average {load_before} before, {doc['load_average_1min']} at the end, "
        f"best of {args.repeat}"
    )
    print(
        f"{'engine':<8}{'workers':>8}{'wall_s':>9}{'logs/s':>9}{'x vs 1':>8}"
        f"{'task_s/log':>11}{'cpu_s/log':>10}{'rerun_s':>9}{'init_s':>8}  same"
    )
    for r in rows:
        init = "-" if r["init_s"] is None else f"{r['init_s']:.2f}"
        print(
            f"{r['engine']:<8}{r['workers']:>8}{r['wall_s']:>9.2f}{r['logs_per_s']:>9.3f}"
            f"{r['speedup_vs_1_worker']:>8.2f}{r['s_per_log_in_task']:>11.2f}"
            f"{r['cpu_s_per_log']:>10.2f}"
            f"{r['rerun_s']:>9.2f}{init:>8}  " + ("yes" if r["same_calibrations"] else "NO")
        )
    print(
        f"Ray overhead per log (ray 1 CPU vs local 1 worker): {overhead:.3f} s fresh, "
        f"{overhead_cached:.3f} s when every stage is reused"
    )
    ok = all(r["same_calibrations"] for r in rows)
    if threads is not None:
        print(
            f"\nthread limits: the {args.logs} logs in a process pool (forkserver), "
            "each library's threads limited to one per log or left at its defaults"
        )
        print(
            f"{'limits':<12}{'workers':>8}{'wall_s':>9}{'x vs 1':>8}{'cpu_s/log':>10}"
            f"{'threads/worker':>16}{'cpu_s other threads':>21}"
        )
        for r in threads:
            print(
                f"{r['limits']:<12}{r['workers']:>8}{r['wall_s']:>9.2f}"
                f"{r['speedup_vs_1_worker']:>8.2f}{r['cpu_s_per_log']:>10.3f}"
                f"{r['threads_per_worker']:>16}{r['other_threads_cpu_s']:>21.2f}"
            )
    if long is not None:
        print(
            f"\none log of {long['frames']} frames, {long['shards']} shards of "
            f"{args.shard_s:g} s (--shard-s) or auto, against the log in one task "
            "(local, 1 worker)"
        )
        print(
            f"{'engine':<8}{'workers':>8}{'shard_s':>9}{'shards':>8}{'wall_s':>9}"
            f"{'x vs 1 task':>13}  same bytes"
        )
        for r in long["rows"]:
            shard = "-" if r["shard_s"] is None else str(r["shard_s"])
            merged = "-" if "shards" not in r else str(r["shards"])
            same_bytes = "-" if "same_bytes" not in r else ("yes" if r["same_bytes"] else "NO")
            print(
                f"{r['engine']:<8}{r['workers']:>8}{shard:>9}{merged:>8}{r['wall_s']:>9.2f}"
                f"{r['speedup_vs_one_task']:>13.2f}  {same_bytes}"
            )
        print(
            f"shard plan from the MCAP message index: {long['plan_cpu_s']:.4f} CPU s; by "
            f"reading the camera messages: {long['plan_by_reading_cpu_s']:.4f} CPU s; "
            "same plan: " + ("yes" if long["same_plan"] else "NO")
        )
        ok = ok and long["same_plan"] and all(r.get("same_bytes", True) for r in long["rows"])
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
