"""Scheduling (`nxtform.rt`): a real-time thread's children start at normal priority, and a
thread's nice and policy are given back as they were found."""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import threading

import pytest

from nxtform.rt import ENV_NO_PRIORITY, ThreadPriority, realtime_thread

if not hasattr(os, "sched_setscheduler"):
    pytest.skip("POSIX scheduling only", allow_module_level=True)

CHILD = "import os; print(os.sched_getscheduler(0), os.getpriority(os.PRIO_PROCESS, 0))"


def on_a_thread(work):
    """`work()` on a thread of its own (what it does to its scheduling stays there)."""
    out: list = []
    t = threading.Thread(target=lambda: out.append(work()))
    t.start()
    t.join(30)
    assert out, "the thread did not finish"
    return out[0]


def test_a_program_started_from_a_realtime_thread_runs_at_normal_priority(monkeypatch):
    monkeypatch.delenv(ENV_NO_PRIORITY, raising=False)

    def work():
        got = realtime_thread()
        child = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True,
                               timeout=30)
        return got, os.sched_getscheduler(0), child.stdout.split()

    got, mine, child = on_a_thread(work)
    if not got:
        pytest.skip("SCHED_RR not permitted here")
    assert mine & ~getattr(os, "SCHED_RESET_ON_FORK", 0) == os.SCHED_RR
    assert int(child[0]) == os.SCHED_OTHER, child


def test_a_thread_priority_kept_before_a_change_is_given_back(monkeypatch):
    monkeypatch.delenv(ENV_NO_PRIORITY, raising=False)
    nice_now = os.getpriority(os.PRIO_PROCESS, 0)
    if os.geteuid() != 0 and resource.getrlimit(resource.RLIMIT_NICE)[0] < 20 - nice_now:
        pytest.skip("lowering nice back is not permitted here (root or RLIMIT_NICE)")

    def work():
        before = ThreadPriority.now()
        os.setpriority(os.PRIO_PROCESS, 0, before.nice + 1)  # always permitted
        raised = bool(realtime_thread())
        changed = ThreadPriority.now()
        before.restore()
        return before, changed, raised, ThreadPriority.now()

    before, changed, raised, after = on_a_thread(work)
    assert changed != before
    assert changed.nice == before.nice + 1
    assert (changed.policy & ~getattr(os, "SCHED_RESET_ON_FORK", 0) == os.SCHED_RR) == raised
    assert after == before
