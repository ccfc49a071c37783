"""`px4mix inspect` and `px4mix convert`."""

from __future__ import annotations


def register(sub) -> None:
    pass
