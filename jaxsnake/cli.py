"""The `jaxsnake` command line: `demo`, `simulate`, `sweep`, `optimise` and `fit`.

Each command lives in `jaxsnake/commands/<name>.py` and provides `HELP` (one line),
`add_arguments(parser)` and `run(args) -> int`; what they share is in
`jaxsnake/commands/_common.py`. A bad configuration raises `jaxsnake.config.ConfigError`
and a bad command line `CommandLineError`; either is reported as one message and exit
code 2. `jaxsnake`, `python -m jaxsnake` and `python -m jaxsnake.cli` all run `main`.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from .commands._common import CommandLineError

__all__ = ["COMMANDS", "CommandLineError", "build_parser", "main"]

COMMANDS = ("demo", "simulate", "sweep", "optimise", "fit")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxsnake",
        description="Differentiable simulation of planar snake robots (Liljebäck et al. 2013, ch. 2).",
    )
    from . import __version__

    parser.add_argument("--version", action="version", version=f"jaxsnake {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        module = importlib.import_module(f".commands.{name}", __package__)
        sub = subparsers.add_parser(name, help=module.HELP, description=module.__doc__)
        module.add_arguments(sub)
        sub.set_defaults(run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    from .config import ConfigError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args) or 0)
    except (ConfigError, CommandLineError) as error:
        print(f"jaxsnake {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"jaxsnake {args.command}: interrupted; finished work is kept", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
