"""Scheduling rows: what the control loop asks for (`nxtform.rt`), whether this user gets it.

The loop's thread runs at SCHED_RR `RT_PRIORITY` and every thread at nice `NICE`; without them
a shared machine misses deadlines (docs in `nxtform.rt`). An unprivileged user gets them through
RLIMIT_RTPRIO and RLIMIT_NICE (set in /etc/security/limits.d, read at login); root or
CAP_SYS_NICE needs neither. Each is also tried, in a thread that ends right after, since a
container or a cgroup can refuse what the limits allow.
"""

from __future__ import annotations

import os
import resource
from collections.abc import Callable

from nxtform.bringup.rows import Row, System, bounded, ok, todo
from nxtform.rt import ENV_NO_PRIORITY, NICE, RT_PRIORITY, raise_priority, realtime_thread

RT_CHECK = "realtime scheduling"
NICE_CHECK = "nice priority"
LIMITS_FILE = "/etc/security/limits.d/nxtform.conf"


def try_realtime() -> bool:
    """SCHED_RR granted to a throwaway thread."""
    return bool(bounded(lambda: realtime_thread(RT_PRIORITY), 2.0, "doctor-rt"))


def try_nice() -> bool:
    """nice NICE granted to a throwaway thread (Linux applies nice per thread)."""
    return bounded(lambda: raise_priority(NICE), 2.0, "doctor-nice") != "normal"


def _disabled(system: System, check: str) -> Row | None:
    if system.environ.get(ENV_NO_PRIORITY):
        return todo(check, f"{ENV_NO_PRIORITY} is set: the loop runs at normal priority",
                    f"unset {ENV_NO_PRIORITY}")
    return None


def realtime_row(system: System, trial: Callable[[], bool] = try_realtime) -> Row:
    """SCHED_RR RT_PRIORITY for the loop's thread."""
    off = _disabled(system, RT_CHECK)
    if off is not None:
        return off
    soft, _ = system.getrlimit(resource.RLIMIT_RTPRIO)
    limit = "unlimited" if soft == resource.RLIM_INFINITY else str(soft)
    who = "root" if system.euid == 0 else f"RLIMIT_RTPRIO {limit}"
    if system.euid != 0 and soft != resource.RLIM_INFINITY and soft < RT_PRIORITY:
        return todo(RT_CHECK, f"RLIMIT_RTPRIO is {limit}, the loop asks for SCHED_RR "
                    f"{RT_PRIORITY}", f"add '{_user()} - rtprio {RT_PRIORITY}' to {LIMITS_FILE}, "
                    "then log out and in again")
    if not trial():
        return todo(RT_CHECK, f"{who} allows SCHED_RR {RT_PRIORITY}, but it was refused "
                    "(a container or a cgroup without a real-time budget)",
                    "run nxtform on the machine itself, or give its cgroup cpu.rt_runtime_us")
    return ok(RT_CHECK, f"SCHED_RR {RT_PRIORITY} granted ({who})")


def nice_row(system: System, trial: Callable[[], bool] = try_nice) -> Row:
    """nice NICE for every thread (RLIMIT_NICE's ceiling is 20 - limit)."""
    off = _disabled(system, NICE_CHECK)
    if off is not None:
        return off
    soft, _ = system.getrlimit(resource.RLIMIT_NICE)
    need = 20 - NICE
    who = "root" if system.euid == 0 else f"RLIMIT_NICE {soft}"
    if system.euid != 0 and soft != resource.RLIM_INFINITY and soft < need:
        return todo(NICE_CHECK, f"RLIMIT_NICE is {soft} (nice {20 - soft} at best), the loop "
                    f"asks for nice {NICE}", f"add '{_user()} - nice {NICE}' to {LIMITS_FILE}, "
                    "then log out and in again")
    if not trial():
        return todo(NICE_CHECK, f"{who} allows nice {NICE}, but it was refused",
                    "run nxtform on the machine itself, not in a container")
    return ok(NICE_CHECK, f"nice {NICE} granted ({who})")


def _user() -> str:
    try:
        return os.getlogin()
    except OSError:
        return os.environ.get("USER", "@users")
