"""Example rigs shipped in ``rigs/`` at the repository root, by preset name."""

from __future__ import annotations

from pathlib import Path

from replay.errors import ReplayError

RIGS_DIR = Path(__file__).resolve().parent.parent / "rigs"


def preset_names() -> list[str]:
    """Names of the shipped rigs (file stems in ``rigs/``)."""
    return sorted(p.stem for p in RIGS_DIR.glob("*.yaml"))


def resolve_rig(name_or_path: str) -> Path:
    """A rig YAML path from a preset name (``lab4``) or a path."""
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        if not p.is_file():
            raise ReplayError(f"{p}: rig file not found")
        return p
    candidate = RIGS_DIR / f"{name_or_path}.yaml"
    if candidate.is_file():
        return candidate
    raise ReplayError(
        f"unknown rig preset {name_or_path!r}; presets: {', '.join(preset_names())} "
        "(or give a path to a rig YAML)"
    )
