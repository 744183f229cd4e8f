"""The live status line of a flight: mission time and slot errors, from a thread of its own."""

from __future__ import annotations

import sys
import threading
from typing import Any

import numpy as np

from nxtform.runtime.flight import Flight


class Progress:
    """Prints a status line about once a second from its own thread (never the loop's)."""

    def __init__(self, flight: Flight, clock: Any, duration: float, quiet: bool) -> None:
        self.flight, self.clock, self.duration = flight, clock, duration
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True, name="progress")
        self.quiet = quiet

    def __enter__(self) -> Progress:
        if not self.quiet:
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        if not self.quiet and sys.stderr.isatty():
            print(file=sys.stderr)

    def _run(self) -> None:
        tty = sys.stderr.isatty()
        while not self._stop.wait(1.0 if tty else 5.0):
            t = self.clock.now() - self.flight.t0
            e = self.flight.last_error * 100
            line = (
                f"t {t:6.1f}/{self.duration:.0f} s   slot error mean {np.mean(e):5.1f} cm"
                f"   worst {np.max(e):5.1f} cm"
            )
            print(("\r" + line) if tty else line, end="" if tty else "\n", file=sys.stderr)
