"""Standard-library names that Python 3.10 (ROS 2 Humble's) lacks, for every package.

``StrEnum`` is :class:`enum.StrEnum` on Python >= 3.11 and :class:`StrEnumCompat`, an
equivalent ``str`` mix-in enum, on 3.10: members compare equal to their values, and
``str()`` and ``format()`` give the value (not ``Class.MEMBER``), as 3.11's class does.
"""

from __future__ import annotations

import sys
from enum import Enum

__all__ = ["StrEnum", "StrEnumCompat"]


class StrEnumCompat(str, Enum):
    """A ``str`` enum whose ``str()`` and ``format()`` are its value (3.11's StrEnum)."""

    def __str__(self) -> str:
        return str(self.value)

    def __format__(self, format_spec: str) -> str:
        return format(str(self.value), format_spec)


if sys.version_info >= (3, 11):
    from enum import StrEnum  # novermin (guarded by the version check)
else:  # pragma: no cover - Python 3.10 only
    StrEnum = StrEnumCompat
