"""What the commands share: the usage error, the argparse types and options, float64, the
output folder that appears whole or not at all. (Configurations, the commands' own
tables `[optimise]` and `[fit]` included, are read by `jaxsnake.config.read_toml`.)

`CommandLineError` lives here, not in `jaxsnake.cli`, so that a command raising it and
`jaxsnake.cli.main` catching it name the same class however the command line is started
(`jaxsnake`, `python -m jaxsnake` or `python -m jaxsnake.cli`).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import shutil
import tempfile

from .._files import current_umask


class CommandLineError(Exception):
    """A user error on the command line or in a configuration: one message, exit code 2."""


def positive_int(text: str) -> int:
    """An argparse type: a positive integer."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def positive_float(text: str) -> float:
    """An argparse type: a finite positive number."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"expected a positive number, got {text!r}")
    return value


def add_dpi_argument(parser: argparse.ArgumentParser, pictures: str = "the pictures") -> None:
    """`--dpi`, the resolution of `pictures` (default 150)."""
    parser.add_argument(
        "--dpi",
        type=positive_float,
        default=150.0,
        help=f"resolution of {pictures} in dots per inch (default: 150)",
    )


def add_output_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of a rollout's pictures and animation (`demo`, `simulate`)."""
    parser.add_argument(
        "--no-animation", action="store_true", help="skip the animation (the slowest output)"
    )
    parser.add_argument(
        "--max-frames",
        type=positive_int,
        default=120,
        metavar="N",
        help="the most frames in the animation (default: 120)",
    )
    parser.add_argument(
        "--fps",
        type=positive_float,
        default=20.0,
        help="frames per second of the animation (default: 20)",
    )
    add_dpi_argument(parser)


def enable_float64() -> None:
    """The command line computes in float64, as the physics is checked in."""
    import jax

    jax.config.update("jax_enable_x64", True)


@contextlib.contextmanager
def output_directory(out: str):
    """Yield a folder to write the results into: `out` itself when it exists, or a temporary
    folder beside it that is renamed to `out` once everything is written (and removed if
    anything fails, so that no half-written `out` is left behind)."""
    out = os.path.abspath(out)
    if os.path.exists(out):
        if not os.path.isdir(out):
            raise CommandLineError(f"--out {out} exists and is not a folder")
        yield out
        return
    parent = os.path.dirname(out)
    created = []
    probe = parent
    while not os.path.exists(probe):
        created.append(probe)
        probe = os.path.dirname(probe)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(out)}.", suffix=".tmp", dir=parent)
    try:
        yield tmp
        os.chmod(tmp, 0o777 & ~current_umask())
        os.rename(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        for folder in created:  # the parents this call made, innermost first
            with contextlib.suppress(OSError):
                os.rmdir(folder)
        raise
