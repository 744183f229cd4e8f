"""The `nxtform` command: finds one module per subcommand in `nxtform.commands` and runs it.

Bad input (a config error, an unknown name) ends with one line on stderr and exit code 2, the
same code argparse uses for a bad option.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from collections.abc import Sequence
from typing import NoReturn

from nxtform import __version__, commands
from nxtform.errors import ConfigError, UsageError

__all__ = ["EXIT_BAD_INPUT", "UsageError", "build_parser", "main"]

EXIT_BAD_INPUT = 2


class OneLineParser(argparse.ArgumentParser):
    """argparse's parser whose errors are one line (no usage block above it), like every other
    bad input: `nxtform fly: error: argument --view: expected ... (nxtform fly --help)`. The
    subcommands' parsers are of the same class (argparse makes them with the parent's)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="nxtform",
        description="Formation control of LEGO NXT robots from an overhead camera.",
    )
    parser.add_argument("--version", action="version", version=f"nxtform {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for info in sorted(pkgutil.iter_modules(commands.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):  # a command's own parts, not a command
            continue
        module = importlib.import_module(f"nxtform.commands.{info.name}")
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; returns its exit code (2 for bad input, the options' too, and 0 for
    --help: argparse's exits are returned, not raised, so a caller in process sees them)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else EXIT_BAD_INPUT
    try:
        return int(args.func(args) or 0)
    except (ConfigError, UsageError) as exc:
        print(f"nxtform {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print(f"nxtform {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
