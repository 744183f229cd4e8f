"""A small set of the random scenarios of tools/scenarios.py, in CI: no collisions."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "tools"))
import scenarios


@pytest.mark.slow
@pytest.mark.parametrize("k", range(4))
def test_random_scenario_has_no_collision(tmp_path, k):
    mission = scenarios.make_mission(k, seed=0, duration=45.0)
    s = scenarios.run_one(mission, tmp_path, seed=k)
    assert s["collisions"] == 0, s
    assert s["min_pair_distance_m"] > 0.18
