"""A Zenoh session as nxtform opens one: peer mode, explicit endpoints, no scouting.

Nothing is found by multicast: each end listens on and connects to the endpoints its file
names, so what talks to what is what the configuration says (and works on loopback, where
multicast often does not). A bad or busy endpoint is one line naming it.
"""

from __future__ import annotations

import json
import socket
from collections.abc import Callable
from typing import Any

from nxtform.errors import ConfigError


def zenoh_config(listen: tuple[str, ...], connect: tuple[str, ...]) -> Any:
    """Zenoh's configuration for a peer on these endpoints only."""
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    # A peer that is not there yet (an agent started before its controller) is retried.
    c.insert_json5("connect/timeout_ms", "0")
    return c


def open_session(listen: tuple[str, ...], connect: tuple[str, ...], who: str) -> Any:
    """An open Zenoh session; a listen endpoint that cannot be bound is a ConfigError."""
    import zenoh

    try:
        return zenoh.open(zenoh_config(listen, connect))
    except zenoh.ZError as exc:
        raise ConfigError(f"{who}: cannot open a Zenoh session listening on "
                          f"{', '.join(listen) or 'nothing'}, connecting to "
                          f"{', '.join(connect) or 'nothing'}: expected free, reachable "
                          f"endpoints ({str(exc).split(' at /')[0] or 'ZError'})"
                          ) from None


def direct(callback: Callable[[Any], None]) -> Any:
    """`callback` as a Zenoh handler run on the thread that received the sample.

    zenoh-python's default hands each sample to a Python thread of its own first: one more
    thread to wake (and schedule on a loaded machine) between the network and the callback,
    on the path of every command and every camera's poses. A direct callback must not block:
    ours only check a message and file it, or leave it in a link's mailbox.
    """
    import zenoh

    return zenoh.handlers.Callback(callback, indirect=False)


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """tcp/<host>:<a port free now>, for a dry run's endpoints on loopback."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"
