"""Checkpoints of a sweep: finished chunks on disk, under a key of everything that
determines the result, so that an interrupted sweep resumes where it stopped.

A chunk file is an uncompressed `.npz` of the per-rollout arrays (`OUTPUTS`) and three
entries that let it check itself: the format string, the sweep's key, and a SHA-256
checksum over the format, the key and every array's name, dtype, shape and bytes.
Every chunk file is written atomically (a temporary file in the same folder, then a
rename), so a chunk on disk is either whole or absent; a file that was damaged
afterwards (truncated, overwritten), that belongs to another sweep, or whose arrays do
not have the shapes the sweep expects is not trusted: `read_chunk` says why, and the
sweep computes that chunk again.
"""

from __future__ import annotations

import hashlib
import os
import re

import numpy as np

from ._files import write_npz_atomic
from ._reprs import stable_repr
from ._trajectory import PER_ROLLOUT_FIELDS

__all__ = [
    "OUTPUTS",
    "checksum",
    "chunk_path",
    "read_chunk",
    "seal",
    "sweep_key",
    "write_chunk",
]

# The per-rollout arrays a chunk holds; the robot and the save times come from the inputs.
OUTPUTS = PER_ROLLOUT_FIELDS
# The version of the chunk files' layout; it enters the key, so files written under
# another layout sit in another folder and are never read.
_FORMAT = "jaxsnake-sweep-3"
# The entries of a chunk file besides `OUTPUTS`.
_FORMAT_ENTRY, _KEY_ENTRY, _CHECKSUM_ENTRY = "format", "sweep_key", "checksum"


def sweep_key(leaves, treedef, parts: dict) -> str:
    """A hex key of the sweep: the chunk format, the package version, the tree structure,
    every leaf's path and value, and the other `parts` that determine the result."""
    from ._version import __version__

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


def checksum(arrays: dict[str, np.ndarray], key: str) -> str:
    """SHA-256 (hex) over the format, the sweep's `key` and, for each of `OUTPUTS` in
    order, its name, dtype, shape and bytes."""
    digest = hashlib.sha256()
    for text in (_FORMAT, key):
        digest.update(text.encode() + b"\0")
    for name in OUTPUTS:
        array = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}\0{array.dtype.str}\0{array.shape}\0".encode())
        digest.update(array.tobytes())
    return digest.hexdigest()


def seal(arrays: dict[str, np.ndarray], key: str) -> dict[str, np.ndarray]:
    """The contents of a chunk file: the `OUTPUTS` of `arrays`, the format, the sweep's
    `key` and their checksum."""
    contents = {name: np.asarray(arrays[name]) for name in OUTPUTS}
    contents[_FORMAT_ENTRY] = np.asarray(_FORMAT)
    contents[_KEY_ENTRY] = np.asarray(key)
    contents[_CHECKSUM_ENTRY] = np.asarray(checksum(contents, key))
    return contents


def write_chunk(path: str, contents: dict[str, np.ndarray]) -> None:
    """Write one finished chunk (`seal`'s contents) atomically: a temporary file in the
    same folder, then rename."""
    write_npz_atomic(path, contents)


def read_chunk(
    path: str, key: str, shapes: dict[str, tuple]
) -> tuple[dict[str, np.ndarray] | None, str | None]:
    """A finished chunk from disk: `(arrays, None)` when the file at `path` is a whole
    chunk of the sweep `key` with the expected `shapes`; `(None, None)` when there is no
    file; `(None, reason)` when there is one that cannot be trusted, `reason` saying why."""
    if not os.path.exists(path):
        return None, None
    entries = (*OUTPUTS, _FORMAT_ENTRY, _KEY_ENTRY, _CHECKSUM_ENTRY)
    try:
        with open(path, "rb") as file:
            if file.read(2) != b"PK":
                return None, "unreadable: not an .npz (zip) archive"
        with np.load(path, allow_pickle=False) as data:
            missing = [name for name in entries if name not in data.files]
            if missing:
                return None, f"no entry {', '.join(missing)}"
            arrays = {name: np.array(data[name]) for name in entries}
    # Whatever a damaged file makes NumPy or zipfile raise (BadZipFile, EOFError, a CRC
    # error, an unexpected pickle, ...), the chunk is simply computed again.
    except Exception as error:
        return None, f"unreadable: {type(error).__name__}: {error}"
    stored = {name: str(arrays.pop(name)[()]) for name in (_FORMAT_ENTRY, _KEY_ENTRY)}
    if stored[_FORMAT_ENTRY] != _FORMAT:
        return None, f"written in format {stored[_FORMAT_ENTRY]!r}, not {_FORMAT!r}"
    if stored[_KEY_ENTRY] != key:
        return None, f"belongs to another sweep (key {stored[_KEY_ENTRY]})"
    if str(arrays.pop(_CHECKSUM_ENTRY)[()]) != checksum(arrays, key):
        return None, "fails its checksum"
    wrong = [name for name in OUTPUTS if arrays[name].shape != tuple(shapes[name])]
    if wrong:
        found = ", ".join(
            f"{name} {arrays[name].shape} not {tuple(shapes[name])}" for name in wrong
        )
        return None, f"has the wrong shapes ({found})"
    return arrays, None
