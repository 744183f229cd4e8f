"""The help a new user reads first: every option of every command says what it is and its
default, and the examples are commands that parse, naming files the repository ships."""

from __future__ import annotations

import argparse
import re
import shlex
from pathlib import Path

import pytest

from nxtform.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[2]
# calibrate and doctor are another session's
COMMANDS = ("fly", "track", "record", "markers", "bricks", "world")


def command_parsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


@pytest.mark.parametrize("command", COMMANDS)
def test_every_option_has_help_and_says_its_default(command):
    p = command_parsers()[command]
    formatter = p._get_formatter()
    for action in p._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        name = "/".join(action.option_strings)
        assert action.help and len(action.help) >= 10, f"{command} {name}: no help"
        shown = formatter._expand_help(action)
        if action.default is not None and action.default is not False:
            assert "default" in shown, f"{command} {name}: its default is not shown: {shown!r}"


@pytest.mark.parametrize("command", ["fly", "track", "record", "bricks"])
def test_numbers_show_their_unit_beside_the_default(command):
    """A number's default says its unit: seconds, Hz, frames a second (not a bare 60.0)."""
    p = command_parsers()[command]
    formatter = p._get_formatter()
    for action in p._actions:
        if isinstance(action.default, float):
            shown = formatter._expand_help(action)
            assert re.search(r"default: [0-9.]+ (s|Hz|mm|ms|m/s|frames/s)\)", shown), shown


def example_commands(text: str) -> list[list[str]]:
    """The `nxtform ...` lines of a help text (a line ending in a backslash goes on), without
    their comment (after two spaces or more) and an environment variable before them."""
    joined = re.sub(r"\\\n\s*", " ", text)
    out = []
    for line in joined.splitlines():
        line = line.strip()
        if "nxtform " not in line.split("  ")[0]:
            continue
        words = shlex.split(re.split(r"\s{2,}", line)[0])
        while words and "=" in words[0]:
            words.pop(0)
        if words and words[0] == "nxtform":
            out.append(words[1:])
    return out


@pytest.mark.parametrize("command", COMMANDS)
def test_examples_parse_and_name_shipped_files(command, capsys):
    p = command_parsers()[command]
    text = p.format_help()
    examples = example_commands(p.epilog or "")
    assert examples, f"{command}: no examples"
    parser = build_parser()
    for argv in examples:
        try:
            parser.parse_args(argv)
        except SystemExit:
            pytest.fail(f"{command}: example does not parse: nxtform {' '.join(argv)}: "
                        f"{capsys.readouterr().err}")
    for path in re.findall(r"\b(?:configs|calibration)/[\w./-]+\.yaml", text):
        assert (ROOT / path).is_file(), f"{command} --help names {path}, not in the repository"


def test_help_exits_0_in_process(capsys):
    assert main(["fly", "--help"]) == 0
    out = capsys.readouterr().out
    assert "--max-speed M_S" in out and "configs/missions/loss_recovery.yaml" in out


def test_readme_examples_name_shipped_files():
    """The README's commands name files that are there (the mission of its example first)."""
    readme = (ROOT / "README.md").read_text()
    assert "--mission configs/missions/loss_recovery.yaml" in readme
    for path in set(re.findall(r"\b(?:configs|calibration)/[\w./-]+\.yaml", readme)):
        assert (ROOT / path).is_file(), f"README names {path}, not in the repository"
