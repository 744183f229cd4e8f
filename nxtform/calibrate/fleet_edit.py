"""Write the first-flight check's fixes into the user's fleet file, changing only the values it
fixes: comments, order, layout and flow or block style are kept.

The file is composed with PyYAML (nodes know where they start and end in the text): a value
present is replaced in place, a key missing is added after the robot's `name` (`, key: value`
in a flow mapping, a line of its own in a block one). The result must read back as a fleet
with the fixed values, or nothing is written; the old file is kept beside it as `.bak`.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import yaml

from nxtform.config import ConfigError, Section, parse_fleet


def _entries(text: str, source: str) -> dict[str, yaml.MappingNode]:
    """The robots' mapping nodes by name."""
    try:
        root = yaml.compose(text)
    except yaml.YAMLError:
        raise ConfigError(f"{source}: not valid YAML: not changed") from None
    robots = None
    if isinstance(root, yaml.MappingNode):
        robots = next((v for k, v in root.value if k.value == "robots"), None)
    if not isinstance(robots, yaml.SequenceNode):
        raise ConfigError(f"{source}: robots: expected a list of robots: not changed")
    out = {}
    for item in robots.value:
        if isinstance(item, yaml.MappingNode):
            name = next((v.value for k, v in item.value if k.value == "name"), None)
            if isinstance(name, str):
                out[name] = item
    return out


def _edits(item: yaml.MappingNode, fix: dict[str, object]) -> list[tuple[int, int, str]]:
    """(start, end, new text) replacements that set `fix` in one robot's mapping."""
    edits = []
    keys = {k.value: (k, v) for k, v in item.value}
    name_key, name_value = keys["name"]
    for key, value in fix.items():
        text = str(value)
        if key in keys:
            v = keys[key][1]
            edits.append((v.start_mark.index, v.end_mark.index, text))
        elif item.flow_style:
            at = name_value.end_mark.index
            edits.append((at, at, f", {key}: {text}"))
        else:
            at = name_value.end_mark.index
            edits.append((at, at, "\n" + " " * name_key.start_mark.column + f"{key}: {text}"))
    return edits


def apply_fleet_fix(path: str | Path, fixes: dict[str, dict[str, object]]) -> Path | None:
    """Set each robot's fixed keys in the fleet file at `path`; returns the backup written
    (None when there was nothing to fix). ConfigError, file untouched, when it cannot."""
    p = Path(path)
    fixes = {name: fix for name, fix in fixes.items() if fix}
    if not fixes:
        return None
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read it to write the fix ({exc})") from None
    entries = _entries(text, str(p))
    edits = []
    for name, fix in fixes.items():
        if name not in entries:
            raise ConfigError(f"{p}: no robot {name} to fix: not changed")
        edits += _edits(entries[name], fix)
    new = text
    for start, end, repl in sorted(edits, reverse=True):
        new = new[:start] + repl + new[end:]
    fleet = parse_fleet(Section(yaml.safe_load(new), str(p)))
    for name, fix in fixes.items():
        robot = fleet.by_name(name)
        wrong = {k: getattr(robot, k) for k, v in fix.items() if getattr(robot, k) != v}
        if wrong:
            raise ConfigError(f"{p}: the fix of {name} did not read back ({wrong}): not changed")
    backup = p.with_name(p.name + ".bak")
    tmp = p.with_name(p.name + ".tmp")
    try:
        shutil.copyfile(p, backup)
        tmp.write_text(new, encoding="utf-8")
        os.replace(tmp, p)
    except OSError as exc:
        raise ConfigError(f"{p}: cannot write the fix ({exc.strerror or exc})") from None
    return backup
