"""Descriptions of values that are the same in every process: what a sweep's checkpoint
key hashes, and what a grid sweep's dataset records of its fixed parameters."""

from __future__ import annotations

import re

__all__ = ["stable_repr"]


def stable_repr(value) -> str:
    """A description of a non-array value that is the same in every process (a function
    by its qualified name, an object without its memory address)."""
    if callable(value) and hasattr(value, "__qualname__"):
        return f"{getattr(value, '__module__', '')}.{value.__qualname__}"
    return re.sub(r" at 0x[0-9a-fA-F]+", "", repr(value))
