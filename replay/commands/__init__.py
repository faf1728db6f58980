"""Subcommands of ``ballcal``: one module per command group, each with ``register(sub)``."""
