"""One run's lifecycle, the same for every flight: signals, status, brake first, summary.

A `Session` is one flight's pieces (the whole loop's devices and world, or the in-process
dry run's world); `run` drives it: start, fly, and on every exit path (the end, SIGTERM, Ctrl-C,
an error, a device that gives up) brake every motor before anything else, release the rest,
write summary.json, print the closing lines, and say in one line why a run did not complete.
A run that did not complete ends by saying where its output so far is (its folder and the files
there): the line of bad input found half-way names it, Ctrl-C and a lost device say it last.
"""

from __future__ import annotations

import signal
import sys
from pathlib import Path
from typing import Any, Protocol

from nxtform.errors import ConfigError, UsageError
from nxtform.runtime.report import print_summary, write_summary, written_files


class RunEndedError(Exception):
    """A run that cannot go on, with the status line and exit code to end it with; `device`
    when the camera, a brick or (in a dry run) the world process is the cause."""

    def __init__(self, status: str, code: int = 1, device: bool = False) -> None:
        super().__init__(status)
        self.status, self.code, self.device = status, code, device


class TerminatedError(Exception):
    """SIGTERM before the loop was running."""


class Session(Protocol):
    """What `run` drives, in this order: start, fly; then brake, release, summary, end."""

    out: Path
    # Errors of a device (the world's control socket, say) that end a run with one line.
    device_errors: tuple[type[BaseException], ...]

    def start(self) -> None:
        """Open the devices and build the flight (may raise RunEndedError)."""

    def fly(self) -> tuple[str, int]:
        """Run the loop to its end; returns (status, exit code)."""

    def stop_loop(self) -> None:
        """End the loop after its current tick (SIGTERM while flying)."""

    def brake(self) -> None:
        """Stop every motor (bounded): the first thing of every exit path."""

    def release(self) -> None:
        """Close what is still open (bounded), the telemetry last."""

    def summary(self, status: str) -> dict[str, Any]:
        """The run's figures, for summary.json."""

    def end(self) -> None:
        """After the summary is written (a dry run's world process goes)."""

    def cause(self) -> str:
        """More about a device that ended the run (a world's last log lines), or ""."""


def run(session: Session) -> int:
    """Fly `session` through its whole lifecycle; returns the exit code (0: completed or
    stopped by SIGTERM, 130: Ctrl-C). Bad input found half-way (ConfigError, UsageError) is
    raised again after the summary, its message saying where the output so far is; other
    exceptions but a device's are raised after the summary as they are."""
    flying = False
    bad_input: ConfigError | UsageError | None = None

    def on_term(*_: object) -> None:
        if not flying:
            raise TerminatedError
        session.stop_loop()

    previous = signal.signal(signal.SIGTERM, on_term)
    status, code, device = "failed before the loop started", 1, False
    summary: dict[str, Any] = {}
    try:
        session.start()
        flying = True
        status, code = session.fly()
    except RunEndedError as end:
        status, code, device = end.status, end.code, end.device
    except TerminatedError:
        status, code = "stopped by SIGTERM", 0
    except KeyboardInterrupt:
        status, code = "interrupted", 130
    except session.device_errors as exc:
        status, device = f"failed: {exc}", True
    except (ConfigError, UsageError) as exc:
        status, bad_input = f"failed: {exc}", exc
    except BaseException as exc:
        status = f"failed: {type(exc).__name__}: {exc}"
        raise
    finally:
        try:
            session.brake()
        finally:
            signal.signal(signal.SIGTERM, previous)
            try:
                session.release()
            finally:
                try:
                    summary = session.summary(status)
                    write_summary(session.out / "summary.json", summary)
                finally:
                    session.end()  # a world process goes even if its figures could not
    if bad_input is not None:
        raise type(bad_input)(f"{bad_input}; {output_so_far(session.out)}") from None
    print_summary(summary, session.out)
    if code:
        detail = session.cause() if device else ""
        print(f"nxtform fly: {status}{detail}", file=sys.stderr)
        print(f"nxtform fly: {output_so_far(session.out)}", file=sys.stderr)
    return code


def output_so_far(out: Path) -> str:
    """Where a run that did not complete left its output: the folder and the files in it."""
    files = written_files(out)
    if not files:
        return f"the run wrote nothing to {out}/"
    return f"the run's output so far is in {out}/ ({', '.join(files)})"
