"""Example rigs shipped in ``rigs/`` at the repository root, by preset name.

An installed wheel carries them as the data-only package ``ballcal.replay.rigs`` (pyproject
maps the top-level ``rigs/`` folder there); an editable install of a checkout has no
``replay/rigs/`` and uses the repository's ``rigs/``.
"""

from __future__ import annotations

from pathlib import Path

from ballcal.replay.errors import ReplayError


def _rigs_dir() -> Path:
    here = Path(__file__).resolve().parent
    installed = here / "rigs"  # site-packages/ballcal/replay/rigs/ (wheel install)
    if installed.is_dir():
        return installed
    return here.parent / "rigs"  # the checkout's top-level rigs/


RIGS_DIR = _rigs_dir()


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
    names = ", ".join(preset_names()) or f"none found in {RIGS_DIR}"
    raise ReplayError(
        f"unknown rig preset {name_or_path!r}; presets: {names} (or give a path to a rig YAML)"
    )
