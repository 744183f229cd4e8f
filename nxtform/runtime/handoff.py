"""A bounded hand-over from the loop thread to one writer thread: the loop never waits on it.

The run's writers (telemetry.csv, run.mcap) do their formatting and disk work on a thread of
their own. The loop thread only `offer`s an item (`put_nowait`); the writer thread takes every
item waiting, hands the batch to its handler, and goes back to waiting (with a timeout, so that
`close` is never stuck behind a silent queue). If the writer falls behind by more than
`max_pending` items, the loop's items are dropped and counted rather than the loop slowed.
With `batch_s` the writer thread instead sleeps that long between batches: the loop's offer
then wakes no thread (a wake-up a tick costs the loop thread tens of microseconds on a busy
machine, measured with tools/bench_mcap.py), at the price of up to `batch_s` of delay.
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from collections.abc import Callable
from typing import Generic, TypeVar

T = TypeVar("T")

# How long the writer thread waits for an item before looking again (it also ends on close).
POLL_S = 1.0


class Handoff(Generic[T]):
    """Items from the loop thread to `handle(batch)` on a daemon thread named `name`."""

    def __init__(self, name: str, handle: Callable[[list[T]], None],
                 max_pending: int = 1000, batch_s: float = 0.0) -> None:
        self._handle = handle
        self._batch_s = batch_s
        self._queue: queue.Queue[T | None] = queue.Queue(max_pending)
        self.dropped = 0  # items the loop offered while the queue was full
        self.error: BaseException | None = None  # what stopped the writer thread, if anything
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def offer(self, item: T) -> bool:
        """Queue `item` without waiting; False (and counted) if the queue is full."""
        try:
            self._queue.put_nowait(item)
        except queue.Full:
            self.dropped += 1
            return False
        return True

    def _run(self) -> None:
        try:
            done = False
            while not done:
                if self._batch_s > 0:
                    time.sleep(self._batch_s)
                try:
                    got = [self._queue.get(timeout=POLL_S)]
                except queue.Empty:
                    continue
                while True:
                    try:
                        got.append(self._queue.get_nowait())
                    except queue.Empty:
                        break
                batch: list[T] = []
                for item in got:
                    if item is None:
                        done = True
                        break
                    batch.append(item)
                if batch:
                    self._handle(batch)
        except BaseException as exc:  # kept for close() and the summary to report
            self.error = exc

    def close(self, timeout_s: float = 5.0) -> None:
        """Let the writer finish what is queued, then end its thread (bounded by timeout_s)."""
        if self._thread.is_alive():
            with contextlib.suppress(queue.Full):
                self._queue.put(None, timeout=timeout_s)
            self._thread.join(timeout_s)

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()
