"""Checkpoints of a sweep: finished chunks on disk, under a key of everything that
determines the result, so that an interrupted sweep resumes where it stopped.

Every chunk file is written atomically (a temporary file in the same folder, then a
rename), so a chunk on disk is either whole or absent.
"""

from __future__ import annotations

import hashlib
import os
import re

import numpy as np

from ._files import write_npz_atomic

__all__ = ["OUTPUTS", "chunk_path", "read_chunk", "stable_repr", "sweep_key", "write_chunk"]

# The per-rollout arrays a chunk holds; the robot and the save times come from the inputs.
OUTPUTS = ("x", "u", "work", "absolute_work", "period", "success", "num_steps")
_FORMAT = "jaxsnake-sweep-1"


def stable_repr(value) -> str:
    """A description of a non-array value that is the same in every process."""
    if callable(value) and hasattr(value, "__qualname__"):
        return f"{getattr(value, '__module__', '')}.{value.__qualname__}"
    return re.sub(r" at 0x[0-9a-fA-F]+", "", repr(value))


def sweep_key(leaves, treedef, parts: dict) -> str:
    """A hex key of the sweep: the package version, the tree structure, every leaf's path and
    value, and the other `parts` that determine the result."""
    from . import __version__

    digest = hashlib.sha256()

    def add(text: str):
        digest.update(text.encode())
        digest.update(b"\0")

    add(_FORMAT)
    add(__version__)
    add(re.sub(r" at 0x[0-9a-fA-F]+", "", str(treedef)))
    for leaf in leaves:
        add(leaf.path)
        if leaf.is_array:
            array = np.ascontiguousarray(leaf.value)
            add(f"{array.dtype.str}{array.shape}")
            digest.update(array.tobytes())
        else:
            add(stable_repr(leaf.value))
    for name in sorted(parts):
        value = parts[name]
        add(name)
        if isinstance(value, np.ndarray):
            add(f"{value.dtype.str}{value.shape}")
            digest.update(np.ascontiguousarray(value).tobytes())
        else:
            add(stable_repr(value))
    return digest.hexdigest()[:24]


def chunk_path(directory: str, index: int) -> str:
    return os.path.join(directory, f"chunk-{index:06d}.npz")


def write_chunk(path: str, arrays: dict[str, np.ndarray]) -> None:
    """Write one finished chunk atomically: a temporary file in the same folder, then rename."""
    write_npz_atomic(path, arrays)


def read_chunk(path: str, shapes: dict[str, tuple]) -> dict[str, np.ndarray] | None:
    """A chunk from disk, or None if it is missing or not the expected one."""
    if not os.path.exists(path):
        return None
    try:
        with np.load(path) as data:
            arrays = {name: np.array(data[name]) for name in OUTPUTS}
    except (OSError, KeyError, ValueError, EOFError):
        return None
    if any(arrays[name].shape != shapes[name] for name in OUTPUTS):
        return None
    return arrays
