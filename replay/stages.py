"""Stage bookkeeping: keys from inputs and parameters, and the run report that records them.

A stage's key is the SHA-256 of its name, the fingerprints of its input files
and its parameters. The run report (``LOG.run.json`` beside the outputs) keeps
each stage's key and output; a stage is reused when its output exists and its
recorded key equals the key it would have now. Fingerprints read the file's
size, its modification time and hashes of its first and last MiB, so keying a
multi-GB log costs milliseconds.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from replay.errors import ReplayError

_EDGE_BYTES = 1 << 20


def file_fingerprint(path: Path) -> str:
    """Hex digest identifying a file's content (size, mtime, first and last MiB)."""
    try:
        st = path.stat()
        h = hashlib.sha256()
        h.update(f"{st.st_size}:{st.st_mtime_ns}".encode())
        with open(path, "rb") as f:
            h.update(f.read(_EDGE_BYTES))
            if st.st_size > _EDGE_BYTES:
                f.seek(max(st.st_size - _EDGE_BYTES, _EDGE_BYTES))
                h.update(f.read(_EDGE_BYTES))
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read: {exc.strerror}") from exc
    return h.hexdigest()


def stage_key(name: str, inputs: dict[str, str], params: dict[str, Any]) -> str:
    """Key of a stage run: its name, input fingerprints (role -> digest) and parameters."""
    doc = json.dumps({"stage": name, "inputs": inputs, "params": params}, sort_keys=True)
    return hashlib.sha256(doc.encode()).hexdigest()[:32]


@dataclass
class StageRecord:
    """One stage in the run report."""

    key: str
    output: str
    params: dict[str, Any]
    seconds: float = 0.0


@dataclass
class RunReport:
    """``LOG.run.json``: what ran, with which parameters, producing which outputs."""

    path: Path
    source_log: str = ""
    stages: dict[str, StageRecord] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def load(cls, path: Path) -> RunReport:
        """Read a report; a missing or unreadable one is an empty report (nothing reused)."""
        report = cls(path=path)
        try:
            doc = json.loads(path.read_text(encoding="utf-8"))
            report.source_log = str(doc.get("source_log", ""))
            for name, rec in doc.get("stages", {}).items():
                report.stages[name] = StageRecord(
                    key=str(rec["key"]),
                    output=str(rec["output"]),
                    params=dict(rec.get("params", {})),
                    seconds=float(rec.get("seconds", 0.0)),
                )
            report.summary = dict(doc.get("summary", {}))
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return cls(path=path)
        return report

    def reusable(self, stage: str, key: str) -> bool:
        """True if ``stage`` last ran with ``key`` and its output is still there."""
        rec = self.stages.get(stage)
        return rec is not None and rec.key == key and Path(rec.output).exists()

    def record(self, stage: str, rec: StageRecord) -> None:
        """Store a stage's record and write the report atomically."""
        self.stages[stage] = rec
        self.save()

    def invalidate_after(self, stage: str, order: list[str]) -> None:
        """Forget the stages after ``stage`` in ``order`` (their inputs changed)."""
        for later in order[order.index(stage) + 1 :]:
            self.stages.pop(later, None)

    def save(self) -> None:
        """Write the report (temp file + rename, so it is never half-written)."""
        doc = {
            "source_log": self.source_log,
            "stages": {
                name: {"key": r.key, "output": r.output, "params": r.params, "seconds": r.seconds}
                for name, r in self.stages.items()
            },
            "summary": self.summary,
        }
        tmp = self.path.with_name(self.path.name + ".partial")
        tmp.write_text(json.dumps(doc, indent=2, sort_keys=True), encoding="utf-8")
        os.replace(tmp, self.path)
