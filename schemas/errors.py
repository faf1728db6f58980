"""Errors of the ``schemas`` package, and the root every ballcal error derives from."""

from __future__ import annotations


class BallcalError(Exception):
    """Root of ballcal's errors. Each package has one subclass; the CLI turns any
    of them into a one-line message and a non-zero exit code."""


class SchemaError(BallcalError):
    """A rig file, log or message does not match what ballcal expects.

    The message always names the file (when there is one), the key path or
    topic, and what was expected, e.g.
    ``rig.yaml: sensors[1].camera_matrix: expected a 3x3 matrix, got 2 rows``.
    """

    key_path: str | None
    """The rig key path the error is about (``sensors[1].camera_matrix``; ``""`` for the
    whole document), where the validator knows it; None otherwise."""

    def __init__(self, *args: object, key_path: str | None = None) -> None:
        super().__init__(*args)
        self.key_path = key_path
