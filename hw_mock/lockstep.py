"""Lockstep: a controller holds the world's clock and moves it tick by tick (`--fast`).

Protocol, on one connection to the world's control socket, one JSON object a line each way:

    -> {"cmd": "lockstep"}
    <- {"t": <world time>, "frame_t0": .., "frame_period_s": .., "publish_lag_s": .., ...}
    -> {"cmd": "advance", "to": <t>, "expect": {"<robot>": <telegrams>}, "events": [..]}
    <- {"t": <t>, "frames": <frames published>, "barrier_timeouts": <n>}
    -> {"cmd": "release"}            (or the connection closes, or no request for handover_s)
    <- {"t": <world time>}

An advance first waits (bounded) until each brick has read as many telegrams on its current
link as the controller says it wrote (`expect`): what the controller sent during its tick reaches
the world before time moves, however the two processes were scheduled. Those telegrams are then
admitted to the Bluetooth channel model at the world's time plus `host_delay_s` (the tick's own
computing time, which is zero on a held clock), the mission `events` are acted out, and the
world is stepped to `to` event by event: deliveries and replies when the channel model says,
camera frames when their exposure ends plus a modelled drawing time, true poses at TRUTH_HZ.
When the controller is gone (closed connection, or silent for `handover_s` of wall time: a
killed controller) the world runs free again, so the bricks' lease stops the robots as it would
on a real floor.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

from hw_mock.world_events import apply_world_event

if TYPE_CHECKING:
    from hw_mock.process import WorldProcess

# How long an advance waits for the telegrams the controller says it wrote (wall time).
BARRIER_S = 0.5
# Drawing a frame, as the free-running camera takes about this long after its exposure ends.
RENDER_MODEL_S = 0.003
# Bounded work per advance: a step never stands still, but never loop forever either.
MAX_EVENTS = 100_000


class Stepper:
    """Moves a held world: barrier, admission, then events in time order up to `to`."""

    def __init__(self, wp: WorldProcess, host_delay_s: float) -> None:
        self.wp = wp
        self.host_delay_s = float(host_delay_s)
        self.barrier_timeouts = 0
        self.advances = 0

    def begin(self) -> dict[str, Any]:
        """Hold the clock and the bricks; returns the world time and the camera's grid."""
        wp = self.wp
        t = wp.clock.hold()
        for server in wp.farm.servers:
            server.hold()
        return {"t": t, "frame_t0": wp.frame_t0, "frame_period_s": wp.frame_period_s,
                "publish_lag_s": wp.o.exposure_s / 2 + RENDER_MODEL_S,
                "host_delay_s": self.host_delay_s, "fps": wp.o.fps}

    def end(self) -> float:
        """Hand the clock back: the bricks serve on their own and time runs on from here."""
        for server in self.wp.farm.servers:
            server.release()
        return self.wp.clock.release()

    def advance(self, to: float, expect: dict[str, int], events: list[dict[str, Any]]
                ) -> dict[str, Any]:
        wp = self.wp
        self._barrier(expect)
        with wp.clock.mutex:
            now = wp.clock.now()
            for ev in events:
                apply_world_event(wp, ev)
            for server in wp.farm.servers:
                server.admit_held(now + self.host_delay_s)
            half = wp.o.exposure_s / 2
            for _ in range(MAX_EVENTS):
                t_frame = wp.frame_time(wp.next_frame) + half + RENDER_MODEL_S
                t_next = min(to, t_frame, wp.next_truth,
                             min(s.next_due() for s in wp.farm.servers))
                t_next = max(t_next, now)
                wp.world.advance_to(t_next)
                wp.clock.set(t_next)
                now = t_next
                for server in wp.farm.servers:
                    server.run_due(now)
                if now >= t_frame:
                    wp.publish_frame(wp.next_frame)
                    wp.next_frame += 1
                if now >= wp.next_truth:
                    wp.sample_truth()
                if now >= to:
                    break
        self.advances += 1
        return {"t": wp.clock.now(), "frames": wp.bus.frames,
                "barrier_timeouts": self.barrier_timeouts}

    def _barrier(self, expect: dict[str, int]) -> None:
        """Wait until every brick has read what the controller wrote to it (bounded)."""
        servers = [(self.wp.farm.server(name), int(n)) for name, n in expect.items()]
        t_end = time.monotonic() + BARRIER_S
        while any(s.frames_in_session < n and s.connected for s, n in servers):
            if time.monotonic() > t_end:
                self.barrier_timeouts += 1
                return
            time.sleep(0.0001)
