"""Mission events that act on the world (lose, restore, add_obstacle), sent to the world process.

On the whole loop the world is another process: `WorldEventForwarder.post` is called from the
control loop's thread and only queues the event; a daemon thread of its own sends each one as
an `event` request (hw_mock.world_events has the protocol) with the `send` callable it was given,
so that this module does not import hw_mock. A failed send is counted, logged and printed once
to stderr; it never reaches the loop.
"""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

from nxtform.scenario.mission import MissionEvent

Send = Callable[[dict[str, Any]], dict[str, Any]]
LogEntry = tuple[float, str, str, Any]  # (mission time, kind, target, reply dict or error text)


def event_request(ev: MissionEvent) -> dict[str, Any]:
    """The world's `event` request for a mission event; ValueError for a switch or a bad event."""
    if ev.kind in ("lose", "restore"):
        if not ev.target:
            raise ValueError(f"mission event {ev.kind} at {ev.at_s:g} s: names no robot")
        return {"cmd": "event", "kind": ev.kind, "robot": ev.target}
    if ev.kind == "add_obstacle":
        o = ev.obstacle
        if o is None:
            raise ValueError(f"mission event add_obstacle at {ev.at_s:g} s: has no obstacle")
        return {"cmd": "event", "kind": "add_obstacle", "x": float(o.x), "y": float(o.y),
                "radius_m": float(o.radius)}
    if ev.kind == "switch":
        raise ValueError("a switch event changes the formation, not the world: nothing to send")
    raise ValueError(f"mission event kind: expected lose, restore or add_obstacle, "
                     f"got {ev.kind!r}")


def event_target(ev: MissionEvent) -> str:
    """What the event acts on, for logs: the robot, or the obstacle's centre and radius."""
    if ev.kind == "add_obstacle" and ev.obstacle is not None:
        o = ev.obstacle
        return f"({o.x:g}, {o.y:g}) r {o.radius:g} m"
    return ev.target


class WorldEventForwarder:
    """Sends posted world events in order on a daemon thread; `close` drains, bounded."""

    def __init__(self, send: Send, *, name: str = "world-events") -> None:
        self._send = send
        self._cond = threading.Condition()
        self._queue: deque[tuple[MissionEvent, float]] = deque()
        self._closing = False
        self.posted = 0
        self.sent = 0
        self.failed = 0
        self.errors: list[str] = []
        self.log: list[LogEntry] = []
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def post(self, ev: MissionEvent, t_mission: float | None = None) -> None:
        """Queue one event (mission time `t_mission`, default `ev.at_s`); never blocks, no I/O."""
        t = ev.at_s if t_mission is None else t_mission
        with self._cond:
            self.posted += 1
            if not self._closing:
                self._queue.append((ev, t))
                self._cond.notify()
                return
        self._fail(ev, t, "the forwarder is closed")  # after the loop: printing is fine here

    def close(self, timeout_s: float = 3.0) -> None:
        """Send what is queued, for at most `timeout_s`; what is left is counted as failed."""
        with self._cond:
            self._closing = True
            self._cond.notify_all()
        self._thread.join(max(0.0, timeout_s))
        with self._cond:
            left = list(self._queue)
            self._queue.clear()
        for ev, t in left:
            self._fail(ev, t, f"not sent: close timed out after {timeout_s:g} s")

    def __enter__(self) -> WorldEventForwarder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def pending(self) -> int:
        with self._cond:
            return len(self._queue)

    def stats(self) -> dict[str, Any]:
        """Counts, errors and what each event got, for summary.json."""
        with self._cond:
            log = [{"t_s": round(t, 3), "kind": k, "target": target,
                    **({"reply": r} if isinstance(r, dict) else {"error": r})}
                   for t, k, target, r in self.log]
            return {"posted": self.posted, "sent": self.sent, "failed": self.failed,
                    "pending": len(self._queue), "errors": list(self.errors), "log": log}

    # ------------------------------------------------------------------ the thread

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._queue and not self._closing:
                    self._cond.wait(0.1)
                if not self._queue:
                    return  # closing and drained
                ev, t = self._queue.popleft()
            self._deliver(ev, t)

    def _deliver(self, ev: MissionEvent, t: float) -> None:
        """Encode and send one event; any failure is recorded, never raised."""
        t0 = time.monotonic()
        try:
            reply = self._send(event_request(ev))
        except Exception as exc:
            why = f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__
            self._fail(ev, t, f"{why} (after {time.monotonic() - t0:.2f} s)")
            return
        with self._cond:
            self.sent += 1
            self.log.append((t, ev.kind, event_target(ev), reply))

    def _fail(self, ev: MissionEvent, t: float, why: str) -> None:
        target = event_target(ev)
        with self._cond:
            self.failed += 1
            self.errors.append(f"{ev.kind} {target}: {why}")
            self.log.append((t, ev.kind, target, why))
        print(f"nxtform fly: world event {ev.kind} {target} failed: {why}", file=sys.stderr,
              flush=True)
