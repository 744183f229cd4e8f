"""A Zenoh session as nxtform opens one: peer mode, explicit endpoints, no scouting.

Nothing is found by multicast: each end listens on and connects to the endpoints its file
names, so what talks to what is what the configuration says (and works on loopback, where
multicast often does not). A bad or busy endpoint is one line naming it.
"""

from __future__ import annotations

import json
import os
import socket
import threading
from collections.abc import Callable
from typing import Any

from nxtform.errors import ConfigError
from nxtform.rt import ENV_NO_PRIORITY, RT_PRIORITY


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


# Zenoh's threads that move samples between the network and the process (its runtime names
# them `tx-<k>` and `rx-<k>`, and starts them when the first link to a peer is made).
NETWORK_THREADS = ("tx-", "rx-")
# Their SCHED_RR priority in an agent's process: just below the threads that keep time
# (`rt.RT_PRIORITY`: fly's loop, the world's camera and physics), above all normal scheduling.
NETWORK_RT_PRIORITY = RT_PRIORITY - 1
_raised: set[int] = set()  # thread ids raised
_callers: set[int] = set()  # threads whose first direct callback has looked
_refused: list[bool] = []  # [True] once the system said no: not asked again
_raised_lock = threading.Lock()


def realtime_network_threads() -> list[str]:
    """Zenoh's network threads of this process at SCHED_RR `NETWORK_RT_PRIORITY`, when
    permitted (root or CAP_SYS_NICE; not with NXTFORM_NO_PRIORITY); idempotent, returns the
    threads raised now. For an agent's process (docs/agents.md: why, and why not the
    controller's)."""
    if os.environ.get(ENV_NO_PRIORITY) or not hasattr(os, "sched_setscheduler") or _refused:
        return []
    raised = []
    with _raised_lock:
        try:
            tids = [int(t) for t in os.listdir("/proc/self/task")]
        except OSError:
            return []
        for tid in tids:
            if tid in _raised:
                continue
            try:
                with open(f"/proc/self/task/{tid}/comm", encoding="utf-8") as f:
                    name = f.read().strip()
            except OSError:
                continue
            if not name.startswith(NETWORK_THREADS):
                continue
            try:
                os.sched_setscheduler(tid, os.SCHED_RR, os.sched_param(NETWORK_RT_PRIORITY))
            except PermissionError:
                _refused.append(True)  # not permitted: none will be
                return raised
            except OSError:  # the thread has ended
                continue
            _raised.add(tid)
            raised.append(name)
    return raised


def direct(callback: Callable[[Any], None], raise_network: bool = False) -> Any:
    """`callback` as a Zenoh handler run on the thread that received the sample.

    zenoh-python's default hands each sample to a Python thread of its own first: one more
    thread to wake (and schedule on a loaded machine) between the network and the callback,
    on the path of every command and every camera's poses. A direct callback must not block:
    ours only check a message and file it, or leave it in a link's mailbox. With
    `raise_network` (an agent's process, not the controller's), the first sample a thread
    delivers raises Zenoh's network threads (`realtime_network_threads`: they exist by then).
    """
    import zenoh

    if not raise_network:
        return zenoh.handlers.Callback(callback, indirect=False)

    def first_then(sample: Any) -> None:
        me = threading.get_native_id()
        if me not in _callers:
            _callers.add(me)
            realtime_network_threads()
        callback(sample)

    return zenoh.handlers.Callback(first_then, indirect=False)


def free_tcp_endpoint(host: str = "127.0.0.1") -> str:
    """tcp/<host>:<a port free now>, for a dry run's endpoints on loopback."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return f"tcp/{host}:{s.getsockname()[1]}"
