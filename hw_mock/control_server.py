"""The world's control socket: what a lab has but the robots' controller does not.

One JSON object a line each way on a Unix socket (nxtform's client: `nxtform.simlink.client`):
`status` (motor states as the bricks applied them), `clock`, `camera` on/off (a fault),
`event` (a mission event acted out: `hw_mock.world_events`), `truth` (true poses and contacts
of a time window), and `lockstep`, a session in which one controller holds the world's clock
(`hw_mock.lockstep`) until it releases it, goes, or falls silent. A bad request is answered
with an error, never raised: it must not end the world.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import tempfile
import threading
from typing import TYPE_CHECKING, Any

from hw_mock.lockstep import Stepper
from nxtform.timebase import ns_to_s, s_to_ns

if TYPE_CHECKING:
    from hw_mock.process import WorldProcess


# How often the accepting thread looks at the world's stop event (a Unix socket's accept
# cannot be woken otherwise): what closing the world waits for at most.
ACCEPT_POLL_S = 0.02


class ControlServer:
    """The socket, its accepting thread and one thread per connection (bounded waits)."""

    def __init__(self, wp: WorldProcess, stop: threading.Event) -> None:
        self.wp = wp
        self._stop = stop
        self._lockstep_busy = threading.Lock()
        self._dir = tempfile.mkdtemp(prefix="nxw-")
        self.path = os.path.join(self._dir, "ctl.sock")
        self._server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._server.bind(self.path)
        self._server.listen(16)
        self._server.settimeout(ACCEPT_POLL_S)
        self._thread: threading.Thread | None = None

    def start(self) -> ControlServer:
        self._thread = threading.Thread(target=self._accept, name="control", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        """After the world's stop event: the thread ends within `ACCEPT_POLL_S`."""
        if self._thread is not None:
            self._thread.join(2.0)
        with contextlib.suppress(OSError):
            self._server.close()
        with contextlib.suppress(OSError):
            os.unlink(self.path)
        with contextlib.suppress(OSError):
            os.rmdir(self._dir)

    def _accept(self) -> None:
        """Accept connections; each is served on a thread of its own (a lockstep session
        stays open for a whole run while one-off requests come and go)."""
        while not self._stop.is_set():
            try:
                conn, _ = self._server.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            threading.Thread(target=self._serve_connection, args=(conn,), name="control-conn",
                             daemon=True).start()

    def _serve_connection(self, conn: socket.socket) -> None:
        """JSON requests, one a line, each answered with one JSON line; errors are replied,
        never raised (a bad request must not end the world)."""
        lines = _Lines(conn)
        with conn:
            conn.settimeout(2.0)
            while not self._stop.is_set():
                try:
                    line = lines.next()
                except OSError:
                    return
                if line is None:
                    return
                try:
                    req = json.loads(line or b"{}")
                    if req.get("cmd") == "lockstep":
                        self._lockstep_session(conn, lines, req)
                        return
                    reply = self.handle(req)
                except Exception as exc:
                    reply = {"error": f"{type(exc).__name__}: {exc}"}
                try:
                    conn.sendall(json.dumps(reply).encode() + b"\n")
                except OSError:
                    return

    def _lockstep_session(self, conn: socket.socket, lines: _Lines, req: dict[str, Any]
                          ) -> None:
        """Serve one controller holding the clock until it releases it, goes, or falls silent
        for `handover_s` (then the world runs free and the bricks' leases take over)."""
        if not self._lockstep_busy.acquire(blocking=False):
            conn.sendall(b'{"error": "another controller holds the clock"}\n')
            return
        handover_s = float(req.get("handover_s", 2.0))
        stepper = Stepper(self.wp, int(req.get("host_delay_ns", s_to_ns(self.wp.host_delay_s))))
        why = "released"
        busy = True
        try:
            conn.sendall(json.dumps(stepper.begin()).encode() + b"\n")
            conn.settimeout(handover_s)
            while not self._stop.is_set():
                try:
                    line = lines.next()
                except TimeoutError:
                    why = f"controller silent for {handover_s:g} s"
                    break
                except OSError as exc:
                    why = f"connection lost ({exc})"
                    break
                if line is None:
                    why = "controller gone"
                    break
                try:
                    r = json.loads(line)
                    cmd = r.get("cmd")
                    if cmd == "advance":
                        reply = stepper.advance(int(r["to_ns"]), dict(r.get("expect", {})),
                                                list(r.get("events", [])))
                    elif cmd == "release":  # free for the next controller before it hears
                        t_end = stepper.end()
                        self._lockstep_busy.release()
                        busy = False
                        conn.sendall(json.dumps({"t_ns": t_end}).encode() + b"\n")
                        return
                    else:
                        reply = self.handle(r)
                except Exception as exc:
                    reply = {"error": f"{type(exc).__name__}: {exc}"}
                conn.sendall(json.dumps(reply).encode() + b"\n")
        except OSError as exc:
            why = f"connection lost ({exc})"
        finally:
            t_end_ns = stepper.end() if self.wp.clock.held else None
            if busy:  # the clock is free: so is the lockstep, for whoever asks next
                self._lockstep_busy.release()
            if t_end_ns is not None:
                print(f"lockstep ended at world time {ns_to_s(t_end_ns):.3f}: {why}; the world "
                      "runs free", flush=True)

    # -------------------------------------------------------------------- requests

    def handle(self, req: dict[str, Any]) -> dict[str, Any]:
        cmd = req.get("cmd")
        wp = self.wp
        if cmd == "status":
            return wp.status()
        if cmd == "clock":  # held: time stands; controlled: a controller holds it
            return {"t_ns": wp.clock.now_ns(), "held": wp.clock.held,
                    "controlled": self._lockstep_busy.locked()}
        if cmd == "pending":
            return {"pending": wp.pending()}
        if cmd == "camera":
            if req.get("on", True):
                wp.camera_on.set()
            else:
                wp.camera_on.clear()
            return {"camera_on": wp.camera_on.is_set()}
        if cmd == "event":
            return wp.act(req)
        if cmd == "truth":
            return wp.truth(int(req["t_from_ns"]), int(req["t_to_ns"]), req.get("out"))
        return {"error": f"unknown request {cmd!r}"}


class _Lines:
    """Newline-delimited messages from a socket (bytes kept between calls)."""

    def __init__(self, conn: socket.socket) -> None:
        self.conn = conn
        self.buf = b""

    def next(self) -> bytes | None:
        """The next line without its newline, None at end of stream; socket timeouts raise."""
        while b"\n" not in self.buf:
            chunk = self.conn.recv(1 << 16)
            if not chunk:
                return None
            self.buf += chunk
        line, self.buf = self.buf.split(b"\n", 1)
        return line
