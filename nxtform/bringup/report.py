"""The doctor's table: one row per check, `ok` and what was found, or `todo` with what is wrong
and what to do; and the same as JSON for machines."""

from __future__ import annotations

import json
from collections.abc import Sequence

from nxtform.bringup.rows import Row


def table(rows: Sequence[Row], title: str) -> str:
    width = max([len("check"), *(len(r.check) for r in rows)])
    lines = [title, f"{'check':<{width}}  {'':4}  found / what to do"]
    for r in rows:
        text = r.detail if r.ok else f"{r.detail}: {r.fix}"
        lines.append(f"{r.check:<{width}}  {'ok' if r.ok else 'todo':<4}  {text}")
    need = sum(not r.ok for r in rows)
    lines.append(f"all {len(rows)} ok" if not need else
                 f"{need} of {len(rows)} need doing")
    return "\n".join(lines)


def as_json(rows: Sequence[Row], dry_run: bool) -> str:
    return json.dumps({"ok": all(r.ok for r in rows), "dry_run": dry_run,
                       "rows": [r.to_dict() for r in rows]}, indent=2)
