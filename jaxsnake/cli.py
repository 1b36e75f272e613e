"""The `jaxsnake` command line: `demo`, `simulate`, `sweep`, `optimise`, `fit` and `orbit`.

Each command lives in `jaxsnake/commands/<name>.py` and provides `HELP` (one line),
`add_arguments(parser)` and `run(args) -> int`; what they share is in
`jaxsnake/commands/_common.py`. `jaxsnake`, `python -m jaxsnake` and
`python -m jaxsnake.cli` all run `main`.

Every misuse and every failure is reported as one line on stderr, `jaxsnake COMMAND:
error: ...`, and an exit code:

- 2, a usage error: a bad command line (argparse's errors, `CommandLineError`) or a bad
  configuration (`jaxsnake.config.ConfigError`, naming the key);
- 1, a run that could not finish: a `RunError` a command raises, a runtime error of
  equinox or XLA (reported by its reason, `failure_reason`), an `OSError` reading or
  writing a file, or any other exception (a bug: the line says so and points to `--debug`);
- 130, interrupted (Ctrl-C).

`--debug`, before or after the command's name, lets the exception through with its
traceback instead. Warnings are printed as one line each too.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import warnings

from .commands._common import CommandLineError, RunError, failure_reason, is_runtime_failure

__all__ = ["COMMANDS", "CommandLineError", "RunError", "build_parser", "main"]

COMMANDS = ("demo", "simulate", "sweep", "optimise", "fit", "orbit")

EPILOG = (
    "Exit status: 0 on success, 1 when a run fails (a rollout, an optimisation or a fit that "
    "cannot finish, or files that cannot be written), 2 for a usage error (a bad option or "
    "configuration); the error is one line on stderr, and --debug shows its full traceback."
)


class _ArgumentParser(argparse.ArgumentParser):
    """argparse's parser with its errors in one line, `PROG: error: MESSAGE (see PROG
    --help)`, and exit code 2 (argparse prints its usage block first)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


class _CommandParser(_ArgumentParser):
    """A command's parser: an argument it does not know is reported under the command's
    name, not only as `jaxsnake: error: unrecognized arguments`."""

    def parse_known_args(self, args=None, namespace=None):
        namespace, extras = super().parse_known_args(args, namespace)
        if extras:
            self.error(f"unrecognized arguments: {' '.join(extras)}")
        return namespace, extras


def build_parser() -> argparse.ArgumentParser:
    parser = _ArgumentParser(
        prog="jaxsnake",
        description="Differentiable simulation of planar snake robots (Liljebäck et al. 2013, ch. 2).",
        epilog=EPILOG,
    )
    from ._version import __version__

    parser.add_argument("--version", action="version", version=f"jaxsnake {__version__}")
    parser.add_argument(
        "--debug",
        action="store_true",
        help="on an error, show the full traceback instead of one line",
    )
    subparsers = parser.add_subparsers(
        dest="command", metavar="COMMAND", required=True, parser_class=_CommandParser
    )
    for name in COMMANDS:
        module = importlib.import_module(f".commands.{name}", __package__)
        sub = subparsers.add_parser(name, help=module.HELP, description=module.__doc__)
        module.add_arguments(sub)
        # also accepted after the command's name; SUPPRESS keeps the global one's value
        sub.add_argument(
            "--debug", action="store_true", default=argparse.SUPPRESS, help=argparse.SUPPRESS
        )
        sub.set_defaults(run=module.run)
    return parser


def _one_line(text: str) -> str:
    return " ".join(line.strip() for line in str(text).splitlines() if line.strip())


def _os_error_text(error: OSError) -> str:
    if error.strerror and error.filename is not None:
        paths = f"{error.filename}" + (f" -> {error.filename2}" if error.filename2 else "")
        return f"{paths}: {error.strerror}"
    return _one_line(error) or type(error).__name__


def _explain(error: Exception) -> tuple[int, str]:
    """The exit code and the one-line message of an error a command raised."""
    from .config import ConfigError

    if isinstance(error, (ConfigError, CommandLineError)):
        return 2, _one_line(error)
    if isinstance(error, RunError):
        return 1, _one_line(error)
    if isinstance(error, OSError):
        return 1, _os_error_text(error)
    if is_runtime_failure(error):
        return 1, f"the run failed: {failure_reason(error)}"
    text = _one_line(error)
    return 1, (
        f"unexpected {type(error).__name__}{': ' + text if text else ''} "
        "(a bug; rerun with --debug to see the traceback)"
    )


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.debug:
        return int(args.run(args) or 0)
    prog = f"jaxsnake {args.command}"

    def show_warning(message, category, filename, lineno, file=None, line=None):
        print(f"{prog}: warning: {_one_line(message)}", file=sys.stderr, flush=True)

    with warnings.catch_warnings():
        warnings.showwarning = show_warning
        try:
            return int(args.run(args) or 0)
        except KeyboardInterrupt:
            print(f"{prog}: interrupted; finished work is kept", file=sys.stderr)
            return 130
        except Exception as error:
            code, message = _explain(error)
            print(f"{prog}: error: {message}", file=sys.stderr, flush=True)
            return code


if __name__ == "__main__":
    sys.exit(main())
