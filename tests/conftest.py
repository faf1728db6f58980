"""Shared fixtures: the repository's example rigs."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from ballcal.schemas import Rig, load_rig

REPO = Path(__file__).resolve().parent.parent
RIGS = REPO / "rigs"


@pytest.fixture
def lab_rig() -> Rig:
    """The 4-camera lab rig (rgb reference, mono, ir, depth)."""
    return load_rig(RIGS / "lab4.yaml")


@pytest.fixture
def car_rig() -> Rig:
    """The ATLASCAR2-like car rig of the paper's section 4."""
    return load_rig(RIGS / "atlascar2.yaml")


def centres_log_content(path: Path) -> dict[str, Any]:
    """Everything in a centres log: every message (topic, sequence, log/publish time,
    bytes), every metadata record (the detection summary parsed) and every attachment's
    name, type and bytes: a readable diff where two files that should be equal byte for
    byte are not."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        messages = [
            (ch.topic, m.sequence, m.log_time, m.publish_time, m.data)
            for _, ch, m in reader.iter_messages(log_time_order=False)
        ]
        f.seek(0)
        metadata = {md.name: dict(md.metadata) for md in make_reader(f).iter_metadata()}
        f.seek(0)
        attachments = [(a.name, a.media_type, a.data) for a in make_reader(f).iter_attachments()]
    metadata["ballcal.detect"] = json.loads(metadata["ballcal.detect"]["summary_json"])
    return {"messages": messages, "metadata": metadata, "attachments": attachments}
