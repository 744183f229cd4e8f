"""Zenoh's network threads on the command path are scheduled as the threads that keep time
(`session.realtime_network_threads`): the first sample a direct callback gets raises the
process's `tx-*` and `rx-*` threads to SCHED_RR, and the callback runs on one of them."""

from __future__ import annotations

import os
import threading

import pytest
from support import wait_for

from nxtform.agents import session as zsession
from nxtform.agents.session import direct, free_tcp_endpoint, open_session

if not hasattr(os, "sched_setscheduler") or not os.path.exists("/proc/self/task"):
    pytest.skip("Linux scheduling only", allow_module_level=True)


def _zenoh_threads() -> dict[str, int]:
    """Name -> scheduling policy of this process's Zenoh network threads."""
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/comm", encoding="utf-8") as f:
                name = f.read().strip()
            if name.startswith(zsession.NETWORK_THREADS):
                out[f"{name}/{tid}"] = os.sched_getscheduler(int(tid))
        except OSError:
            continue
    return out


def _permitted() -> bool:
    """SCHED_RR can be had here (root or CAP_SYS_NICE), tried on a throwaway thread."""
    ok = []

    def probe() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_RR, os.sched_param(1))
            ok.append(True)
        except OSError:
            pass

    t = threading.Thread(target=probe)
    t.start()
    t.join(5.0)
    return bool(ok)


def test_a_direct_callback_runs_on_a_raised_network_thread(monkeypatch):
    if not _permitted():
        pytest.skip("SCHED_RR not permitted here")
    monkeypatch.delenv("NXTFORM_NO_PRIORITY", raising=False)
    endpoint = free_tcp_endpoint()
    a = open_session((endpoint,), (), "a")
    b = open_session((), (endpoint,), "b")
    got: list[tuple[str, int]] = []

    def on(sample: object) -> None:
        with open("/proc/thread-self/comm", encoding="utf-8") as f:
            got.append((f.read().strip(), os.sched_getscheduler(0)))

    sub = a.declare_subscriber("t/net", direct(on, raise_network=True))
    pub = b.declare_publisher("t/net", express=True)
    try:
        assert wait_for(lambda: (pub.put(b"x"), bool(got))[1], 10.0, 0.05)
        name, policy = got[0]
        assert name.startswith("rx-") and policy == os.SCHED_RR, got[0]
        threads = _zenoh_threads()
        assert any(n.startswith("tx-") for n in threads), threads
        assert set(threads.values()) == {os.SCHED_RR}, threads
    finally:
        sub.undeclare()
        pub.undeclare()
        b.close()
        a.close()
