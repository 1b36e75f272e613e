"""What the commands share: the usage error and the run error, the reason of a failed
rollout in one line, the argparse types and options, float64, the output folder that
appears whole or not at all. (Configurations, the commands' own tables `[optimise]` and
`[fit]` included, are read by `jaxsnake.config.read_toml`.)

`CommandLineError` and `RunError` live here, not in `jaxsnake.cli`, so that a command
raising them and `jaxsnake.cli.main` catching them name the same classes however the
command line is started (`jaxsnake`, `python -m jaxsnake` or `python -m jaxsnake.cli`).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
import re
import shutil
import tempfile
import time
from collections.abc import Callable
from typing import TypeVar

from .._files import current_umask


class CommandLineError(Exception):
    """A user error on the command line or in a configuration: one message, exit code 2."""


class RunError(Exception):
    """A run that could not finish (a rollout, an optimisation or a fit that failed): one
    message, exit code 1. Raised `from` the error behind it, which `--debug` shows."""


# The classes of the errors a failed rollout raises: equinox's own, or XLA's when it carries
# equinox's message (from a host callback, or on an accelerator).
_RUNTIME_ERRORS = ("EquinoxRuntimeError", "EqxRuntimeError", "XlaRuntimeError", "JaxRuntimeError")
# What comes before the message equinox was given, in the text of those errors.
_MESSAGE_MARKERS = ("equinoxruntimeerror: ", "eqxruntimeerror: ", "callback error: ")


def is_runtime_failure(error: BaseException) -> bool:
    """Whether `error` is a runtime error of equinox or XLA: a failed computation (the step
    budget exhausted, a non-finite state, memory exhausted), not a bug in the caller."""
    return any(cls.__name__ in _RUNTIME_ERRORS for cls in type(error).__mro__)


def failure_reason(error: BaseException) -> str:
    """The reason of a failed run, in one line without a stack or debugging advice.

    An equinox runtime error (what `jaxsnake.simulate` raises when the step budget runs out
    or the state becomes non-finite, possibly wrapped in an XLA runtime error) holds the
    stack inside JIT, the message it was given and equinox's debugging advice: the reason
    is the first sentence of that message, e.g. "the maximum number of solver steps was
    reached". Any other error gives its first line. A leading function name ("simulate: ")
    is dropped, since the command says what failed.
    """
    text = str(error).split("\n-------------------", 1)[0]  # equinox's advice follows
    lower = text.lower()
    at = max((lower.rfind(m) + len(m) for m in _MESSAGE_MARKERS if m in lower), default=-1)
    if at >= 0:
        text = re.sub(r"^[\w.]*Error: ", "", text[at:].lstrip())
    else:
        lines = [
            line
            for line in text.splitlines()
            if line.strip() and not line[0].isspace() and not line.startswith("Above is the stack")
        ]
        text = lines[0] if lines else ""
    reason = " ".join(text.split())
    if at >= 0:  # equinox's advice on its own keyword arguments follows the first sentence
        reason = re.split(r"\.\s+(?=[A-Z])", reason, maxsplit=1)[0]
    reason = re.sub(r"^[a-z_][a-z0-9_]*: ", "", reason).rstrip(".")
    if len(reason) > 1 and reason[0].isupper() and not reason[1].isupper():
        reason = reason[0].lower() + reason[1:]
    return reason or type(error).__name__


Result = TypeVar("Result")


def timed_run(what: str, run: Callable[[], Result]) -> tuple[Result, float]:
    """`run()` and its wall time (s). A `RuntimeError` from it, a failed rollout or solve,
    becomes the command's one-line `RunError`: "the {what} failed: {reason}"."""
    started = time.perf_counter()
    try:
        result = run()
    except RuntimeError as error:
        raise RunError(f"the {what} failed: {failure_reason(error)}") from error
    return result, time.perf_counter() - started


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


def add_config_arguments(parser: argparse.ArgumentParser, config: str, example: str) -> None:
    """`--config FILE` (`config` says what it holds), `--out DIR` and `--print-config`
    (which prints `example`), as `configuration_to_run` reads them."""
    parser.add_argument("--config", metavar="FILE", help=config)
    parser.add_argument("--out", metavar="DIR", help="the folder to write the results to")
    parser.add_argument(
        "--print-config",
        action="store_true",
        help=f"print {example} (TOML) to start from, and exit",
    )


def output_options(args) -> dict:
    """The options that `add_output_arguments` added, as the keyword arguments of
    `jaxsnake.commands.simulate.simulate_and_write`."""
    return dict(
        animation=not args.no_animation, max_frames=args.max_frames, fps=args.fps, dpi=args.dpi
    )


def configuration_to_run(args, example) -> dict | None:
    """The configuration that a command reads from `--config FILE` and writes to `--out
    DIR` (both required), in float64; None after `--print-config`, which prints
    `example()` (the configuration to start from) instead.

    **Raises:** `CommandLineError` when `--config` or `--out` is missing, and
    `jaxsnake.config.ConfigError` for a configuration that does not load.
    """
    import sys

    from ..config import dump_config, load_config

    if args.print_config:
        sys.stdout.write(dump_config(example()))
        return None
    if not args.config or not args.out:
        raise CommandLineError(
            "--config FILE and --out DIR are required (start from --print-config)"
        )
    enable_float64()
    return load_config(args.config)


def enable_float64() -> None:
    """The command line computes in float64, as the physics is checked in."""
    import jax

    jax.config.update("jax_enable_x64", True)


def check_output_path(out: str) -> None:
    """Refuse (`CommandLineError`) an `--out` that exists and is not a folder, or that lies
    under a file."""
    out = os.path.abspath(out)
    if os.path.exists(out):
        if not os.path.isdir(out):
            raise CommandLineError(f"--out {out} exists and is not a folder")
        return
    probe = os.path.dirname(out)
    while not os.path.exists(probe):
        probe = os.path.dirname(probe)
    if not os.path.isdir(probe):
        raise CommandLineError(f"--out {out}: {probe} exists and is not a folder")


@contextlib.contextmanager
def output_directory(out: str):
    """Yield a folder to write the results into: `out` itself when it exists, or a temporary
    folder beside it that is renamed to `out` once everything is written (and removed if
    anything fails, so that no half-written `out` is left behind)."""
    out = os.path.abspath(out)
    check_output_path(out)
    if os.path.exists(out):
        yield out
        return
    parent = os.path.dirname(out)
    created = []
    probe = parent
    while not os.path.exists(probe):
        created.append(probe)
        probe = os.path.dirname(probe)
    tmp = None
    try:
        os.makedirs(parent, exist_ok=True)
        try:
            tmp = tempfile.mkdtemp(prefix=f".{os.path.basename(out)}.", suffix=".tmp", dir=parent)
        except OSError as error:  # named by `out`, not by the temporary folder's name
            raise OSError(error.errno, error.strerror, out) from error
        yield tmp
        os.chmod(tmp, 0o777 & ~current_umask())
        os.rename(tmp, out)
    except BaseException:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        for folder in created:  # the parents this call made, innermost first
            with contextlib.suppress(OSError):
                os.rmdir(folder)
        raise
