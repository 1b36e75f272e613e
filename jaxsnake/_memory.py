"""Refuse a rollout too large to fit in memory, before anything is allocated.

The check counts a lower bound on what a run must hold at once, so it refuses only runs
that cannot fit:

- the saved outputs, B x T x (2N + 4 state entries, N - 1 torques, 2 works, and 2 N K
  contact impulses among K obstacles);
- the working memory of the rollouts integrated together (a chunk of C): one N x N
  mass matrix $\\mathbf M_\\theta$ of (2.34a) each.

Real runs need more (the solver's stages, the gradient's checkpoints), so passing the
check does not promise that a run fits; failing it means that it cannot.
"""

from __future__ import annotations

import os

import jax

__all__ = [
    "available_memory",
    "check_fits_in_memory",
    "check_rollouts_fit",
    "format_bytes",
    "robot_rollout_memory",
    "rollout_memory",
]


def rollout_memory(
    n_links: int, n_save: int, batch: int = 1, chunk: int = 1, n_obstacles: int = 0, itemsize=8
) -> int:
    """A lower bound, in bytes, on the memory of `batch` rollouts of an `n_links` robot
    saved at `n_save` times, `chunk` of them integrated together (module docstring)."""
    n, t, b = int(n_links), int(n_save), int(batch)
    per_save = (2 * n + 4) + (n - 1) + 2 + 2 * n * int(n_obstacles)
    saved = b * t * per_save
    working = min(int(chunk), b) * n * n
    return (saved + working) * int(itemsize)


def robot_rollout_memory(robot, n_save: int, batch: int = 1, chunk: int = 1, itemsize=8) -> int:
    """`rollout_memory` of `robot`, counting the obstacles of its environment."""
    environment = robot.environment
    n_obstacles = 0 if environment is None else environment.n_obstacles
    return rollout_memory(robot.n_links, n_save, batch, chunk, n_obstacles, itemsize)


def available_memory() -> int | None:
    """Bytes free on the default device: an accelerator's free memory, or the host's
    available memory (`MemAvailable` of /proc/meminfo) for the CPU; None if unknown."""
    device = jax.devices()[0]
    if device.platform != "cpu":
        stats = device.memory_stats() or {}
        if "bytes_limit" in stats:
            return int(stats["bytes_limit"]) - int(stats.get("bytes_in_use", 0))
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def format_bytes(n: float) -> str:
    """`n` bytes as a short decimal size: '3.2 TB', '401 kB'."""
    for unit in ("B", "kB", "MB", "GB", "TB", "PB", "EB"):
        if abs(n) < 1000 or unit == "EB":
            return f"{n:.3g} {unit}"
        n /= 1000
    raise AssertionError("unreachable")


def check_fits_in_memory(required: int, what: str, advice: str) -> None:
    """Raise `ValueError` saying `what` (which names the parameters), the `required`
    bytes and the memory available, and `advice`, when `required` exceeds what there is."""
    available = available_memory()
    if available is not None and required > available:
        raise ValueError(
            f"{what} need at least {format_bytes(required)} of memory (the saved outputs and "
            f"an N x N mass matrix per rollout integrated at once), but "
            f"{format_bytes(available)} is available; {advice}"
        )


def check_rollouts_fit(robot, n_save: int, batch: int, chunk: int, itemsize: int) -> None:
    """`check_fits_in_memory` for `batch` rollouts of `robot` saved at `n_save` times
    (`ValueError` naming `n_links` and `ts`, and the batch when there is one)."""
    required = robot_rollout_memory(robot, n_save, batch, chunk, itemsize)
    what = f"n_links = {robot.n_links} and {n_save} save times (ts)"
    if batch > 1:
        what += f", for a batch of {batch} rollouts,"
    check_fits_in_memory(required, what, "use fewer links, save times or rollouts")
