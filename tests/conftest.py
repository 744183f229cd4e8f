"""Shared test settings: hypothesis profiles sized for a 2-core CI machine; `support` on the
path for the tests of every package folder (the folders mirror nxtform's packages)."""

import sys
from pathlib import Path

from hypothesis import HealthCheck, settings

settings.register_profile(
    "ci", max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile("ci")
sys.path.insert(0, str(Path(__file__).resolve().parent))
