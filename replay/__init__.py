"""ballcal pipeline runner and command-line interface (may use every other package)."""

from ballcal.replay.errors import ReplayError

__all__ = ["ReplayError"]
