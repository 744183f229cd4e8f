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


def command_names() -> list[str]:
    """The subcommands: one module each in `nxtform.commands` (`_name`: a command's parts)."""
    return sorted(m.name for m in pkgutil.iter_modules(commands.__path__)
                  if not m.name.startswith("_"))


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The whole command line; with `only` a subcommand's name, that subcommand alone (the
    others' modules are not imported: a run launches its world sooner)."""
    parser = OneLineParser(
        prog="nxtform",
        description="Formation control of LEGO NXT robots from an overhead camera.",
    )
    parser.add_argument("--version", action="version", version=f"nxtform {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    names = command_names()
    for name in [only] if only in names else names:
        importlib.import_module(f"nxtform.commands.{name}").register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; returns its exit code (2 for bad input, the options' too, and 0 for
    --help: argparse's exits are returned, not raised, so a caller in process sees them)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    # `nxtform COMMAND ...` builds that command's parser alone; anything else (no command,
    # --help, an unknown name) the whole one, whose messages list every command.
    parser = build_parser(argv[0] if argv else None)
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
