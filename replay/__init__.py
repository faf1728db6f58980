"""ballcal pipeline runner and command-line interface (may use every other package)."""

from replay.errors import ReplayError

__all__ = ["ReplayError"]
