"""A check's result (`Row`), the system the checks read (`System`), and a bounded call.

A row is ok, or names what is wrong and the one thing to do about it. Every path of the system
(sysfs, /dev, /proc) is read under `System.root`, and every probe that could block runs in a
worker with a deadline (`bounded`), so that a hung device ends a check, not the command.
"""

from __future__ import annotations

import os
import resource
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class Row:
    """One line of the doctor's table: `check` is what was looked at, `detail` what was found
    (or what is wrong), `fix` the one thing to do when it is not ok."""

    check: str
    ok: bool
    detail: str
    fix: str = ""

    def to_dict(self) -> dict[str, object]:
        return {"check": self.check, "ok": self.ok, "detail": self.detail, "fix": self.fix}


def ok(check: str, detail: str) -> Row:
    return Row(check, True, detail)


def todo(check: str, detail: str, fix: str) -> Row:
    return Row(check, False, detail, fix)


@dataclass(frozen=True)
class System:
    """The machine as the checks see it: files under `root`, permissions through `access`
    (os.access: it knows ACLs such as udev's uaccess), resource limits through `getrlimit`."""

    root: Path = Path("/")
    access: Callable[[str, int], bool] = os.access
    getrlimit: Callable[[int], tuple[int, int]] = resource.getrlimit
    euid: int = field(default_factory=os.geteuid)
    environ: Mapping[str, str] = field(default_factory=lambda: dict(os.environ))

    def path(self, absolute: str) -> Path:
        """`absolute` (such as /dev/rfcomm0) under the root."""
        return self.root / absolute.lstrip("/")

    def shown(self, p: Path) -> str:
        """A path under the root as the machine names it (/dev/rfcomm0, not /tmp/x/dev/...)."""
        try:
            return "/" + str(p.relative_to(self.root)).lstrip("/")
        except ValueError:
            return str(p)

    def read_text(self, absolute: str | Path, default: str = "") -> str:
        """A small sysfs or proc file's text, stripped; `default` when it cannot be read."""
        p = absolute if isinstance(absolute, Path) else self.path(absolute)
        try:
            return p.read_text(encoding="ascii", errors="replace").strip()
        except OSError:
            return default

    def can_read_write(self, p: Path) -> bool:
        return self.access(str(p), os.R_OK | os.W_OK)


class OverranError(TimeoutError):
    """A bounded call did not finish in time (its worker is left to end by itself)."""


def started(fn: Callable[[], T], name: str = "doctor-probe") -> Callable[[float], T]:
    """Start `fn()` now in a daemon thread (a hung device never holds the process at exit);
    the returned function waits for it up to the seconds it is given and returns its result,
    raises its exception, or raises `OverranError` when it is still running."""
    box: dict[str, object] = {}
    done = threading.Event()

    def work() -> None:
        try:
            box["value"] = fn()
        except BaseException as exc:
            box["error"] = exc
        finally:
            done.set()

    threading.Thread(target=work, name=name, daemon=True).start()

    def wait(timeout_s: float) -> T:
        if not done.wait(max(0.0, timeout_s)):
            raise OverranError(f"no answer within {timeout_s:g} s")
        if "error" in box:
            raise box["error"]  # type: ignore[misc]
        return box["value"]  # type: ignore[return-value]

    return wait


def bounded(fn: Callable[[], T], timeout_s: float, name: str = "doctor-probe") -> T:
    """`fn()` waited for up to `timeout_s` (`started`)."""
    return started(fn, name)(timeout_s)
