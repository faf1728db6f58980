"""Mutated rig files end to end: what `check-rig` accepts must simulate and calibrate.

Each case takes one shipped preset (in turn), replaces one of its values with an odd one
(``tests/fuzzing.py``'s ``ODD_VALUES``: None, 0, -1, ±1e308, 2⁷⁰, NaN, "", a list, 0.5,
1e-9, …) or deletes one key (seeded), and runs what a user runs, in process: ``check-rig``;
if it accepts the rig, ``simulate --frames N`` and ``run``. Prints one row per preset:
cases tried, refused by check-rig (one clean error), accepted, and of the accepted: run to
exit 0, failed later with a clean error (check-rig should have caught it), crashed (a
traceback; must be 0). Then the first few failed-later / crash details.

    .venv/bin/python bench/rig_sweep.py [--cases 150] [--frames 40] [--seed 0]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from collections import Counter
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from tests.fuzzing import ODD_VALUES, classify, rig_leaves, run_cli  # noqa: E402

PRESETS = ("lab4", "figure1", "car", "ring8", "corridor5", "atlascar2")
COLUMNS = ("tried", "refused", "accepted", "ran", "failed-later", "crash")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=150, help="mutated rigs (default 150)")
    ap.add_argument("--frames", type=int, default=40, help="frames simulated (default 40)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the mutations (default 0)")
    args = ap.parse_args()
    import numpy as np
    import yaml

    from ballcal.replay.presets import resolve_rig
    from ballcal.schemas import load_rig, rig_to_dict

    rng = np.random.default_rng(args.seed)
    counts: Counter[tuple[str, str]] = Counter()
    details: list[str] = []
    for i in range(args.cases):
        preset = PRESETS[i % len(PRESETS)]
        doc = rig_to_dict(load_rig(resolve_rig(preset)))
        paths = [p for p in rig_leaves(doc) if p]
        path = paths[int(rng.integers(len(paths)))]
        parent = doc
        for key in path[:-1]:
            parent = parent[key]
        if rng.random() < 0.3 and isinstance(parent, dict):
            del parent[path[-1]]
            what = "deleted"
        else:
            value = ODD_VALUES[int(rng.integers(len(ODD_VALUES)))]
            parent[path[-1]] = value
            what = f"= {value!r}"
        where = f"{preset}: {'.'.join(map(str, path))} {what}"
        counts[(preset, "tried")] += 1
        with tempfile.TemporaryDirectory(prefix="ballcal-rigsweep-") as tmp:
            rig = Path(tmp) / "rig.yaml"
            rig.write_text(yaml.safe_dump(doc, sort_keys=False))
            code, _, err = run_cli(["check-rig", str(rig)])
            outcome, detail = classify(code, err)
            if outcome != "recovered":
                counts[(preset, "crash" if outcome == "crash" else "refused")] += 1
                if outcome == "crash":
                    details.append(f"check-rig crash: {where}: {detail}")
                continue
            counts[(preset, "accepted")] += 1
            log = Path(tmp) / "x.mcap"
            for argv in (
                ["simulate", str(rig), "-o", str(log), "--frames", str(args.frames), "-q"],
                ["run", str(log), "-q"],
            ):
                code, _, err = run_cli(argv)
                outcome, detail = classify(code, err)
                if outcome != "recovered":
                    counts[(preset, "crash" if outcome == "crash" else "failed-later")] += 1
                    details.append(f"{argv[0]} {outcome}: {where}: {detail}")
                    break
            else:
                counts[(preset, "ran")] += 1
    print(f"rig sweep: {args.cases} mutated rigs, {args.frames} frames, seed {args.seed}")
    print(f"{'preset':<10}" + "".join(f" {c:>12}" for c in COLUMNS))
    for preset in (*PRESETS, "all"):
        row = [
            sum(counts[(p, c)] for p in PRESETS) if preset == "all" else counts[(preset, c)]
            for c in COLUMNS
        ]
        print(f"{preset:<10}" + "".join(f" {v:>12}" for v in row))
    for line in details[:10]:
        print(line)


if __name__ == "__main__":
    main()
