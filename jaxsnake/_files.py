"""Atomic file writing: a file appears complete under its name, or not at all."""

from __future__ import annotations

import contextlib
import os
import tempfile


def current_umask() -> int:
    """The process's file-mode creation mask (read without changing it for good)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside `path` (same directory and suffix) to write to; on
    success it replaces `path` with `os.replace`, on error it is removed.

    The file gets the permissions a plain `open` would give it (0666 less the umask), not
    the owner-only ones of `tempfile.mkstemp`.
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    stem, suffix = os.path.splitext(os.path.basename(path))
    fd, tmp = tempfile.mkstemp(prefix=f".{stem}.", suffix=f".tmp{suffix}", dir=directory)
    os.close(fd)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~current_umask())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write `text` (UTF-8) to `path` atomically."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as file:
        file.write(text)


def write_npz_atomic(path: str | os.PathLike, arrays) -> None:
    """Write a mapping of NumPy arrays to `path` as an uncompressed `.npz`, atomically."""
    import numpy as np

    with atomic_path(path) as tmp, open(tmp, "wb") as file:
        np.savez(file, **arrays)
