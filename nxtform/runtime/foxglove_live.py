"""`nxtform fly --foxglove [PORT]`: the run's channels served live over Foxglove's WebSocket.

foxglove-sdk logs each channel to every sink of its `Context`: the server is bound here, before
anything moves (a port that cannot be bound is one line naming it, exit code 2), with a context
of its own and the run's channels (`runtime.run_channels`) made in it before the server starts,
so every viewer is advertised them as it connects (one made later can be lost to a viewer
already connected); run.mcap's writer (`runtime.mcap_log`) then logs into that context, so the
file and the live view get the same messages from the same calls. On 127.0.0.1 unless
`--foxglove-host` says otherwise (then a one-line warning: the robots' data is reachable from
the network). The server advertises no client capability: a viewer can subscribe, never
publish, call or set anything.
"""

from __future__ import annotations

import errno
import ipaddress
import re
import sys
import time
from typing import Any

import foxglove
from foxglove import Context
from foxglove.websocket import WebSocketServer

from nxtform.errors import UsageError
from nxtform.runtime.run_channels import RunChannels

DEFAULT_PORT = 8765  # Foxglove's own default for a WebSocket connection
LOOPBACK = "127.0.0.1"
SCENE_TOPIC = "/arena"  # the scene's topic, sent again every SCENE_EVERY_S (`scene_wanted`)
# The floor's scene is logged once at the start; a viewer that comes later gets it again within
# this long (wall time). A timer rather than the server's subscribe callback: that callback
# runs Python on the server's own thread, inviting a lock-order race with the writer's logging.
SCENE_EVERY_S = 2.0
# foxglove-sdk's "os error N" in the text of a bind failure (it raises a RuntimeError).
_OS_ERROR = re.compile(r"os error (\d+)")


class LiveServer:
    """A bound Foxglove WebSocket server, the context it serves and the run's channels in it."""

    def __init__(self, server: WebSocketServer, context: Context, channels: RunChannels,
                 host: str) -> None:
        self.server = server
        self.context = context
        self.channels = channels
        self.host = host
        self._scene_sent = time.monotonic()
        self._closed = False

    @property
    def port(self) -> int:
        return self.server.port

    @property
    def url(self) -> str:
        return f"ws://{self.host}:{self.port}"

    def scene_wanted(self) -> bool:
        """True when the scene is due again (every `SCENE_EVERY_S`): it is logged once at the
        start, so a viewer that comes later needs it sent again; each call that says so counts
        as the sending."""
        now = time.monotonic()
        if now - self._scene_sent < SCENE_EVERY_S:
            return False
        self._scene_sent = now
        return True

    def close(self) -> None:
        """Stop serving (viewers are disconnected); idempotent."""
        if not self._closed:
            self._closed = True
            self.server.stop()


def is_loopback(host: str) -> bool:
    """Whether `host` names this machine only (127.0.0.0/8, ::1, localhost)."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def serve_live(port: int, host: str = LOOPBACK) -> LiveServer:
    """The live server bound on `host`:`port` (0: any free port) with a fresh context and the
    run's channels in it, made first (`runtime.run_channels`: why never after); a port or
    address that cannot be bound is a UsageError naming the option and what was expected."""
    context = Context()
    channels = RunChannels(context)
    try:
        server = foxglove.start_server(name="nxtform", host=host, port=port, context=context)
    except RuntimeError as exc:
        raise UsageError(bind_advice(port, host, str(exc))) from None
    return LiveServer(server, context, channels, host)


def bind_advice(port: int, host: str, text: str) -> str:
    """One line for a server that could not be bound (`text`: foxglove-sdk's error)."""
    where = f"{host}:{port}"
    found = _OS_ERROR.search(text)
    code = int(found.group(1)) if found else None
    if code == errno.EADDRINUSE:
        return (f"--foxglove {port}: {where} is already in use (another run's Foxglove server, "
                "or another server): expected a free port: choose another, or --foxglove 0 "
                "for any free one")
    if code in (errno.EACCES, errno.EPERM):
        return (f"--foxglove {port}: cannot serve on {where}: permission denied (a port below "
                "1024 needs root): expected a port from 1024 to 65535, e.g. --foxglove 8765")
    if code == errno.EADDRNOTAVAIL or found is None:
        return (f"--foxglove-host {host}: cannot serve on {where}: expected an address of this "
                f"machine (default {LOOPBACK}; 0.0.0.0 for every interface)")
    reason = text.split(": ", 1)[-1]
    return f"--foxglove {port}: cannot serve on {where}: {reason}: choose another port"


def open_live(a: Any) -> LiveServer | None:
    """The server the fly command's options ask for (`--foxglove [PORT]`, `--foxglove-host`),
    bound and announced on stderr, or None."""
    port = getattr(a, "foxglove", None)
    if port is None:
        return None
    host = getattr(a, "foxglove_host", None) or LOOPBACK
    live = serve_live(port, host)
    print(f"nxtform fly: Foxglove live at {live.url} (Foxglove: Open connection, Foxglove "
          "WebSocket; docs/foxglove.md)", file=sys.stderr)
    if not is_loopback(host):
        print(f"nxtform fly: warning: --foxglove-host {host}: the robots' poses, commands and "
              f"camera are reachable from the network at {live.url}, unauthenticated",
              file=sys.stderr)
    return live
