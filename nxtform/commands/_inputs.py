"""The commands' option types and path checks: bad input ends in one line, never a traceback.

Numbers are checked where argparse reads them (a type that raises `ArgumentTypeError` with what
was expected: argparse names the option), so a NaN, an infinity or a negative duration never
reaches a run. Paths are checked before anything is started: an output folder that is a file
or cannot be made, an input that is a folder. Each raises `UsageError` naming the option, the
path and what was expected (`nxtform.cli` turns it into one line and exit code 2).
"""

from __future__ import annotations

import argparse
import contextlib
import math
import os
from collections.abc import Callable
from pathlib import Path

from nxtform.errors import UsageError

__all__ = [
    "HelpFormatter",
    "check_input_file",
    "count",
    "number",
    "output_file",
    "output_folder",
    "port",
]


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """`--help` with each option's default (unless its help says it already, or it has none:
    a switch, an option whose absence means "none") and the epilog's examples as written."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        silent = action.default is None or action.default is False
        if ("default" in text or silent or action.default == argparse.SUPPRESS
                or not action.option_strings):
            return text
        return super()._get_help_string(action)


def number(what: str, lo: float | None = None, hi: float | None = None,
           lo_open: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number within [lo, hi] ((lo, hi] with `lo_open`); `what`
    says what it is with its unit, e.g. "seconds"."""
    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        below = lo is not None and (value <= lo if lo_open else value < lo)
        above = hi is not None and value > hi
        if not math.isfinite(value) or below or above:
            raise argparse.ArgumentTypeError(f"expected {what} {_range(lo, hi, lo_open)}, "
                                             f"got {text!r}")
        return value

    parse.__name__ = what
    return parse


def count(what: str, lo: int = 0, hi: int | None = None) -> Callable[[str], int]:
    """An argparse type: a whole number within [lo, hi]."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = None
        if value is None or value < lo or (hi is not None and value > hi):
            raise argparse.ArgumentTypeError(f"expected {what}, a whole number "
                                             f"{_range(lo, hi, False)}, got {text!r}")
        return value

    parse.__name__ = what
    return parse


def _range(lo: float | None, hi: float | None, lo_open: bool) -> str:
    if lo is not None and hi is not None:
        return f"from {lo:g} to {hi:g}" if not lo_open else f"> {lo:g} and <= {hi:g}"
    if lo is not None:
        return f"> {lo:g}" if lo_open else f">= {lo:g}"
    return f"<= {hi:g}" if hi is not None else "(finite)"


def port(text: str) -> int:
    """An argparse type: a TCP port, 1024-65535 for a user (below needs root), 0 for any
    free port."""
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value <= 65535:
        raise argparse.ArgumentTypeError(
            f"expected a TCP port: 1024 to 65535 (below 1024 needs root), or 0 for any free "
            f"port, got {text!r}")
    return value


def output_folder(path: Path, option: str) -> Path:
    """`path` checked as a folder to write into, made nowhere yet: UsageError if it is a file,
    or cannot be made or written. A folder that is missing is made and taken away again (with
    the parents made for it), so a run that then fails on other input leaves nothing."""
    try:
        if path.exists() and not path.is_dir():
            raise UsageError(f"{option} {path}: expected a folder to write into, got a file")
        missing = [p for p in (path, *path.parents) if not p.exists()]
    except OSError as exc:  # a folder on the way that cannot be looked into
        raise UsageError(f"{option} {path}: cannot reach the folder ({exc.strerror}): expected "
                         "a folder that can be written") from None
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"{option} {path}: cannot make the folder ({exc.strerror}): expected "
                         "a folder that can be written") from None
    finally:
        for p in missing:  # the deepest first
            with contextlib.suppress(OSError):
                p.rmdir()
    if not missing and not os.access(path, os.W_OK | os.X_OK):
        raise UsageError(f"{option} {path}: the folder is not writable: expected a folder "
                         "that can be written")
    return path


def output_file(path: Path, option: str) -> Path:
    """`path` as a file to write: not a folder, its folder made now (UsageError if it cannot
    be)."""
    if path.is_dir():
        raise UsageError(f"{option} {path}: expected a file to write, got a folder")
    output_folder(path.parent, f"{option} {path}: its folder")
    return path


def check_input_file(path: Path, option: str) -> Path:
    """`path` as a file to read: UsageError if it is missing or a folder (its content is the
    reader's to check)."""
    if path.is_dir():
        raise UsageError(f"{option} {path}: expected a file, got a folder")
    if not path.exists():
        raise UsageError(f"{option} {path}: file not found")
    return path
