"""Shared helpers of the benchmark scripts: timing, machine description, atomic output."""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from collections.abc import Callable, Sequence

import numpy as np

from jaxsnake._files import atomic_path

__all__ = [
    "Timing",
    "measure",
    "per_rollout",
    "block",
    "log",
    "machine_info",
    "atomic_write_text",
    "atomic_write_json",
    "atomic_savefig",
    "markdown_table",
    "power_law_exponent",
]


def block(value):
    """Wait for every JAX array in `value` (a pytree) to be computed; return `value`."""
    import jax

    for leaf in jax.tree_util.tree_leaves(value):
        if hasattr(leaf, "block_until_ready"):
            leaf.block_until_ready()
    return value


class Timing:
    """Wall-clock and process-CPU seconds of the repeats of one measurement.

    The CPU time is that of the whole process (every thread), so it counts the work done
    whatever share of the cores the process got: on a shared machine it is the steadier
    figure, while the wall time is what a user waits.
    """

    def __init__(self, wall: Sequence[float], cpu: Sequence[float], first: float | None = None):
        self.wall = list(wall)
        self.cpu = list(cpu)
        self.first = first  # the first call (compilation included), if it was timed

    @property
    def wall_median(self) -> float:
        return statistics.median(self.wall)

    @property
    def cpu_median(self) -> float:
        return statistics.median(self.cpu)

    #: Set when the warm-up ran a cheaper problem: its run time is then not subtracted.
    warmup_is_cheap: bool = False

    @property
    def compile_estimate(self) -> float | None:
        """First call minus a steady-state run: the compile (and tracing) time."""
        if self.first is None:
            return None
        if self.warmup_is_cheap:
            return self.first
        return max(self.first - self.wall_median, 0.0)

    def as_dict(self) -> dict:
        return {
            "wall_s": self.wall,
            "cpu_s": self.cpu,
            "wall_median_s": self.wall_median,
            "cpu_median_s": self.cpu_median,
            "first_call_s": self.first,
            "compile_s": self.compile_estimate,
        }


def measure(
    fn: Callable[[], object],
    *,
    repeats: int = 3,
    warmup: int = 1,
    warmup_fn: Callable[[], object] | None = None,
):
    """Time `fn()` (its JAX outputs blocked on): `warmup` untimed calls of `warmup_fn`
    (default `fn`; the first is timed as `Timing.first`, compilation included), then
    `repeats` timed calls of `fn`.

    A `warmup_fn` that compiles the same function on a cheaper problem (a shorter horizon
    with the same shapes) keeps slow cases affordable; `Timing.first` then holds its time.

    **Returns:** `(Timing, last result)`.
    """
    first = None
    result = None
    for k in range(warmup):
        start = time.perf_counter()
        result = block((warmup_fn or fn)())
        if k == 0:
            first = time.perf_counter() - start
    wall, cpu = [], []
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        result = block(fn())
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    timing = Timing(wall, cpu, first)
    timing.warmup_is_cheap = warmup_fn is not None
    return timing, result


def per_rollout(timing: Timing, batch: int) -> dict:
    """A batch's `Timing` as milliseconds per rollout, with the raw figures beside them."""
    return {
        "wall_ms": 1e3 * timing.wall_median / batch,
        "cpu_ms": 1e3 * timing.cpu_median / batch,
        "compile_s": timing.compile_estimate,
        **{k: v for k, v in timing.as_dict().items() if k != "compile_s"},
    }


def log(message: str) -> None:
    """Print a progress line at once (a long run is watched as it goes)."""
    print(message, flush=True)


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as file:
            for line in file:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine_info() -> dict:
    """Platform, CPU model, core count, load and library versions of this run."""
    import jax
    import jaxlib

    info = {
        "platform": platform.platform(),
        "python": platform.python_version(),
        "cpu_model": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "cpus_usable": len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None,
        "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
        "jax": jax.__version__,
        "jaxlib": jaxlib.__version__,
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "x64": bool(jax.config.jax_enable_x64),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "numpy": np.__version__,
    }
    for name in ("diffrax", "equinox", "scipy", "mujoco", "jaxsnake"):
        try:
            module = __import__(name)
            info[name] = getattr(module, "__version__", "unknown")
        except ImportError:
            info[name] = None
    return info


def _atomic(path: str, write: Callable[[object], None], mode: str) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with atomic_path(path) as tmp, open(tmp, mode) as file:
        write(file)


def atomic_write_text(path: str, text: str) -> None:
    """Write `text` to `path` through a temporary file in the same folder and a rename."""
    _atomic(path, lambda f: f.write(text), "w")


def _jsonable(value):
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if np.isfinite(value) else None
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def atomic_write_json(path: str, data: dict) -> None:
    """Write `data` as indented JSON (non-finite numbers as null), atomically."""
    atomic_write_text(path, json.dumps(_jsonable(data), indent=2, sort_keys=False) + "\n")


def atomic_savefig(figure, path: str, **kwargs) -> None:
    """Save a matplotlib figure atomically (the format from the file name's extension)."""
    fmt = os.path.splitext(path)[1].lstrip(".") or "png"
    _atomic(path, lambda f: figure.savefig(f, format=fmt, **kwargs), "wb")


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence]) -> str:
    """A GitHub-flavoured Markdown table."""

    def cell(value) -> str:
        if value is None:
            return "–"
        if isinstance(value, float):
            if not np.isfinite(value):
                return "–"
            if value != 0 and (abs(value) >= 1e5 or abs(value) < 1e-3):
                return f"{value:.3g}"
            return f"{value:.4g}"
        return str(value)

    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(cell(v) for v in row) + " |" for row in rows]
    return "\n".join(lines)


def power_law_exponent(x: Sequence[float], y: Sequence[float]) -> float:
    """The least-squares slope of log y against log x: y ~ x^slope."""
    lx, ly = np.log(np.asarray(x, float)), np.log(np.asarray(y, float))
    if lx.size < 2:
        return float("nan")
    return float(np.polyfit(lx, ly, 1)[0])
