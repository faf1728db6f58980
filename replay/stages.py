"""Stage bookkeeping: keys from inputs and parameters, and the run report that records them.

A stage's key is the SHA-256 of its name, the content digests of its input
files (SHA-256 of every byte, :func:`content_digest`) and its parameters. The
run report (``LOG.run.json`` beside the outputs) keeps each stage's key, its
outputs and their content digests; a stage is reused only when its recorded key
equals the key it would have now and every recorded output still has its
recorded digest (the pipeline also checks the provenance each output carries).

Digests are cached in the run report by (path, device, inode, size, mtime_ns,
ctime_ns): a file is hashed again only when one of these changes. ``ctime``
cannot be set by the user, so copying another file over a log, even with its
size and mtime restored, invalidates the cached digest.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ballcal.replay.errors import ReplayError
from ballcal.schemas.safeio import write_text_atomic

_HASH_BLOCK = 1 << 20


def _stat_key(st: os.stat_result) -> list[int]:
    return [st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns]


def content_digest(path: Path, cache: dict[str, Any] | None = None) -> str:
    """SHA-256 (hex) of every byte of ``path``, streamed in 1 MiB blocks.

    ``cache``: path -> {"stat": [...], "sha256": ...}; a hit needs the same device,
    inode, size, mtime_ns and ctime_ns, and a miss updates the cache. The stat is
    taken on the open file before and after reading; a file that changed while being
    hashed is not cached.
    """
    key = str(Path(path).absolute())
    try:
        with open(path, "rb") as f:
            before = _stat_key(os.fstat(f.fileno()))
            if cache is not None:
                hit = cache.get(key)
                if isinstance(hit, dict) and hit.get("stat") == before and hit.get("sha256"):
                    return str(hit["sha256"])
            h = hashlib.sha256()
            while block := f.read(_HASH_BLOCK):
                h.update(block)
            after = _stat_key(os.fstat(f.fileno()))
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read: {exc.strerror}") from exc
    digest = h.hexdigest()
    if cache is not None and before == after:
        cache[key] = {"stat": after, "sha256": digest}
    return digest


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
    digests: dict[str, str] = field(default_factory=dict)
    """Output path -> SHA-256 of its content when the stage wrote it."""


@dataclass
class RunReport:
    """``LOG.run.json``: what ran, with which parameters, producing which outputs."""

    path: Path
    source_log: str = ""
    stages: dict[str, StageRecord] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    digest_cache: dict[str, Any] = field(default_factory=dict)
    """Content digests of inputs and outputs, keyed by path (see :func:`content_digest`)."""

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
                    digests={str(k): str(v) for k, v in dict(rec.get("digests", {})).items()},
                )
            report.summary = dict(doc.get("summary", {}))
            report.digest_cache = dict(doc.get("digest_cache", {}))
        except (OSError, ValueError, KeyError, TypeError, AttributeError):
            return cls(path=path)
        return report

    def digest(self, path: Path) -> str:
        """Content digest of ``path``, through this report's cache."""
        return content_digest(path, self.digest_cache)

    def reusable(self, stage: str, key: str) -> bool:
        """True if ``stage`` last ran with ``key`` and its outputs are there, unchanged.

        Every output digest the record holds must match the file now; a record
        without digests (an older report) is not reusable.
        """
        return self.stale_reason(stage, key) == ""

    def stale_reason(self, stage: str, key: str) -> str:
        """Why ``stage``'s recorded output cannot be reused with ``key`` ('' if it can)."""
        rec = self.stages.get(stage)
        if rec is None:
            return "no earlier run recorded"
        if rec.key != key:
            return "inputs or parameters changed"
        if not Path(rec.output).exists():
            return f"{rec.output} is missing"
        if not rec.digests:
            return "the run report records no output digest"
        for out, digest in rec.digests.items():
            p = Path(out)
            if not p.is_file():
                return f"{out} is missing"
            if self.digest(p) != digest:
                return f"{out} is not the file this stage wrote (content changed)"
        return ""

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
                name: {
                    "key": r.key,
                    "output": r.output,
                    "params": r.params,
                    "seconds": r.seconds,
                    "digests": r.digests,
                }
                for name, r in self.stages.items()
            },
            "summary": self.summary,
            "digest_cache": self.digest_cache,
        }
        try:
            write_text_atomic(self.path, json.dumps(doc, indent=2, sort_keys=True))
        except OSError as exc:
            raise ReplayError(f"{self.path}: cannot write run report: {exc.strerror}") from exc
