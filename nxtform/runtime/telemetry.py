"""Telemetry: one CSV row per robot per tick, written and flushed by its own thread.

The loop thread only hands over arrays (`put_nowait`, never blocking on the disk); the writer
thread formats and flushes each batch, so a run that dies half-way leaves every tick it
finished on disk. If the writer falls behind by more than `max_pending` ticks the loop's
rows are dropped and counted rather than the loop being slowed.
"""

from __future__ import annotations

import contextlib
import queue
import threading
from collections.abc import Sequence
from pathlib import Path

import numpy as np

COLUMNS = (
    "t", "robot", "active", "x", "y", "theta", "x_true", "y_true", "theta_true",
    "slot_x", "slot_y", "slot_theta", "v_cmd", "w_cmd", "power_l", "power_r",
    "e_slot", "e_l", "e_theta", "e_y", "saturation",
)


class TelemetryWriter:
    """Appends tick rows to `path` from a background thread; `close()` drains and joins."""

    def __init__(self, path: str | Path, robot_names: Sequence[str], max_pending: int = 1000):
        self.path = Path(path)
        self.names = list(robot_names)
        self._queue: queue.Queue[tuple[float, dict[str, np.ndarray]] | None] = queue.Queue(
            max_pending
        )
        self.dropped = 0
        self.rows_written = 0
        self.error: BaseException | None = None
        self._file = self.path.open("w", encoding="utf-8", newline="")
        self._file.write(",".join(COLUMNS) + "\n")
        self._file.flush()
        self._thread = threading.Thread(target=self._run, name="telemetry", daemon=True)
        self._thread.start()

    def write(self, t: float, columns: dict[str, np.ndarray]) -> None:
        """Queue one tick (arrays of length N keyed by column name; missing ones are NaN)."""
        try:
            self._queue.put_nowait((t, {k: np.array(v, copy=True) for k, v in columns.items()}))
        except queue.Full:
            self.dropped += 1

    def _run(self) -> None:
        try:
            done = False
            while not done:
                try:
                    batch = [self._queue.get(timeout=1.0)]
                except queue.Empty:
                    continue
                while True:
                    try:
                        batch.append(self._queue.get_nowait())
                    except queue.Empty:
                        break
                for entry in batch:
                    if entry is None:
                        done = True
                        break
                    self._write_tick(*entry)
                self._file.flush()
        except BaseException as exc:  # kept for close() and the summary to report
            self.error = exc

    def _write_tick(self, t: float, cols: dict[str, np.ndarray]) -> None:
        n = len(self.names)
        nan = np.full(n, np.nan)
        values = [np.asarray(cols.get(c, nan), dtype=float) for c in COLUMNS[3:]]
        active = np.asarray(cols.get("active", np.ones(n)), dtype=int)
        table = np.column_stack(values)
        lines = []
        for i, name in enumerate(self.names):
            nums = ",".join(f"{x:.6g}" for x in table[i])
            lines.append(f"{t:.4f},{name},{active[i]},{nums}\n")
        self._file.write("".join(lines))
        self.rows_written += n

    def close(self, timeout_s: float = 5.0) -> None:
        """Drain what is queued, flush, close the file (bounded by timeout_s)."""
        if self._thread.is_alive():
            with contextlib.suppress(queue.Full):
                self._queue.put(None, timeout=timeout_s)
            self._thread.join(timeout_s)
        if not self._file.closed:
            self._file.flush()
            self._file.close()
