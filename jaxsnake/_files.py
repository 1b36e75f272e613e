"""Atomic file writing: a file appears complete under its name, or not at all."""

from __future__ import annotations

import contextlib
import glob
import os
import re
import socket
import tempfile

# A temporary file's name carries its owner, `.{stem}.{host}-{pid}.{random}.tmp{suffix}`,
# so that a later process can tell a killed writer's leftovers from a live writer's file.
_OWNER = re.compile(r"^\.(?P<stem>.+)\.(?P<host>[^.]+)-(?P<pid>\d+)\.[^.]+\.tmp(\.[^.]*)?$")


def _host() -> str:
    """This machine's name, as it can stand in a file name (no dots or separators)."""
    return re.sub(r"[^A-Za-z0-9_]", "_", socket.gethostname().split(".")[0]) or "host"


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process: alive
        return True
    return True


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
    the owner-only ones of `tempfile.mkstemp`. Its name carries this host and process, so
    that `remove_stale_temporaries` can remove it should the process be killed mid-write.
    """
    path = os.fspath(path)
    directory = os.path.dirname(os.path.abspath(path))
    stem, suffix = os.path.splitext(os.path.basename(path))
    owner = f"{_host()}-{os.getpid()}"
    fd, tmp = tempfile.mkstemp(prefix=f".{stem}.{owner}.", suffix=f".tmp{suffix}", dir=directory)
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


def remove_stale_temporaries(directory: str | os.PathLike) -> list[str]:
    """Remove the temporary files of `atomic_path` in `directory` that a process of this
    host left behind when it was killed mid-write (its process no longer runs), and return
    their paths. Files of live processes, and of other hosts sharing the folder, are kept.
    """
    removed = []
    host = _host()
    for path in glob.glob(os.path.join(os.fspath(directory), ".*.tmp*")):
        match = _OWNER.match(os.path.basename(path))
        if match is None or match["host"] != host:
            continue
        pid = int(match["pid"])
        if pid == os.getpid() or _process_alive(pid):
            continue
        with contextlib.suppress(FileNotFoundError):
            os.unlink(path)
            removed.append(path)
    return removed
