"""Shared test settings: hypothesis profiles sized for a 2-core CI machine; `support` on the
path for the tests of every package folder (the folders mirror nxtform's packages)."""

import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

from nxtform.rt import ThreadPriority

settings.register_profile(
    "ci", max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile("ci")
sys.path.insert(0, str(Path(__file__).resolve().parent))


@pytest.fixture(autouse=True)
def _priority_left_as_found():
    """No test leaves the test process's thread at another nice or scheduling class: what it
    starts afterwards (a world, a busy process) would inherit it, and later tests would run under
    a load that is not the one they describe."""
    before = ThreadPriority.now()
    yield
    after = ThreadPriority.now()
    if after != before:
        before.restore()
        pytest.fail(f"the test left the process's priority at {after}, not {before}")
