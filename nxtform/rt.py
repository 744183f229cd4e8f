"""Scheduling for the threads that keep time, in the controller and in the simulated world.

Shared by nxtform's loop and hw_mock's world process (both import it; it imports nothing of
either): one place for the priorities and the measurements behind them.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass

# Priorities of the controller and of the simulated world, on a machine shared with other work:
# - every thread of both processes at nice -20 (`raise_priority`, called before any thread is
#   started: Linux applies nice per thread and new threads inherit it). Under CFS/EEVDF such a
#   thread weighs 87 times a nice 0 one; the links' and the bricks' threads (tty I/O) stay there.
# - the threads that keep time, and only they, at SCHED_RR 10 (`realtime_thread`, called on the
#   thread itself): the control loop, the world's camera and physics. They sleep most of each
#   period (the loop uses under 30 % of a core); the kernel's RT throttling is the backstop.
# Measured on this 2-core machine, 20-60 s runs: at normal priority or nice -10 (load average
# 3.5-4.5) 5-18 deadline misses in 20 s and tracker p99 40 ms; loop at SCHED_RR: none. Not
# SCHED_RR for tty threads: at load average 6 an RT thread's pty round trip took up to 3.4 s
# (6.7 ms at normal priority), and with every world thread RT all links timed out at once 4-7
# times a minute. A RT thread also waits for the GIL held by a lower-priority thread of its
# process (priority inversion): hence nice -20 for those.
RT_PRIORITY = 10
NICE = -20
ENV_NO_PRIORITY = "NXTFORM_NO_PRIORITY"


def raise_priority(nice: int = NICE) -> str:
    """Run the calling thread, and the threads it starts afterwards, at `nice`; returns what
    was obtained ("nice -20" or "normal"), for the summary."""
    if os.environ.get(ENV_NO_PRIORITY):
        return "normal"
    try:
        os.setpriority(os.PRIO_PROCESS, 0, nice)
        return f"nice {nice}"
    except (OSError, AttributeError):
        return "normal"


def realtime_thread(priority: int = RT_PRIORITY) -> str:
    """SCHED_RR for the calling thread only, when permitted (root or CAP_SYS_NICE); returns
    "SCHED_RR <priority>", or "" when refused or disabled."""
    if os.environ.get(ENV_NO_PRIORITY):
        return ""
    try:
        policy = os.SCHED_RR | getattr(os, "SCHED_RESET_ON_FORK", 0)
        os.sched_setscheduler(0, policy, os.sched_param(priority))
        return f"SCHED_RR {priority}"
    except (OSError, AttributeError):
        return ""


@dataclass(frozen=True)
class ThreadPriority:
    """The calling thread's nice and scheduling policy, kept before a run raises them, so a run
    made inside a longer-lived process (a test, a notebook) gives them back as it ends. What
    the system cannot tell (no `sched_getscheduler` on macOS) is None and left alone."""

    nice: int | None
    policy: int | None
    rt_priority: int | None

    @staticmethod
    def now() -> ThreadPriority:
        nice = policy = rt = None
        with contextlib.suppress(OSError, AttributeError):
            nice = os.getpriority(os.PRIO_PROCESS, 0)
        with contextlib.suppress(OSError, AttributeError):
            policy, rt = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
        return ThreadPriority(nice, policy, rt)

    def restore(self) -> None:
        """Give the calling thread this policy and nice again (lowering a priority is always
        permitted; raising one back may not be, and then it stays as it is)."""
        if self.policy is not None and self.rt_priority is not None:
            with contextlib.suppress(OSError, AttributeError):
                os.sched_setscheduler(0, self.policy, os.sched_param(self.rt_priority))
        if self.nice is not None:
            with contextlib.suppress(OSError, AttributeError):
                os.setpriority(os.PRIO_PROCESS, 0, self.nice)
