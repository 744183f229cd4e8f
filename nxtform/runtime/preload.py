"""Modules a run needs later, loaded on a thread of their own while it waits for its devices.

scipy.optimize (slot assignment, at the flight's first tick: 0.3-0.4 s to import) and
matplotlib (the plot at the run's end: about 0.3 s) would otherwise be loaded on the loop's
thread. Whoever uses them imports them anyway: an import still under way is waited for, one
that failed is tried again there and fails with its own error.
"""

from __future__ import annotations

import contextlib
import importlib
import threading

from nxtform.runtime.report import load_pyplot

# In the order they are needed.
PRELOADED_MODULES = ("scipy.optimize",)


def preload_for_run() -> threading.Thread:
    """Start loading the heavy modules of a run on a daemon thread; returns the thread."""
    def load() -> None:
        for name in PRELOADED_MODULES:
            with contextlib.suppress(Exception):
                importlib.import_module(name)
        with contextlib.suppress(Exception):
            load_pyplot()

    th = threading.Thread(target=load, name="preload", daemon=True)
    th.start()
    return th
