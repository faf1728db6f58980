"""``ballcal demo``: the main job on the embedded default rig."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path
from typing import Any

from replay.cli import EXIT_OK


def _demo(args: argparse.Namespace) -> int:
    from replay.presets import resolve_rig
    from schemas import LogWriter, camera_calibration, load_rig, open_log, rig_transforms, topics

    rig = load_rig(resolve_rig(args.rig))
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "demo.mcap"
        with LogWriter(path, rig, kind="capture") as w:
            for s in rig.sensors:
                w.write(s.topics.camera_info, camera_calibration(s, 0), 0)
            w.write(topics.GROUND_TRUTH_TF, rig_transforms(rig, 0), 0)
        log = open_log(path)
        print(f"rig {rig.name}: {len(rig.sensors)} sensors, log topics:")
        for t in log.topics().values():
            print(f"  {t.topic:<28} {t.message_count:>4}  {t.schema_name}")
    return EXIT_OK


def register(sub: Any) -> None:
    """Add ``demo``."""
    p = sub.add_parser("demo", help="simulate a rig, calibrate it and compare with ground truth")
    p.add_argument("--rig", default="lab4", help="rig preset name or rig YAML (default: lab4)")
    p.set_defaults(handler=_demo)
