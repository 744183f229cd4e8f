"""A small set of the random scenarios of tools/scenarios.py, in CI: no collisions."""

import contextlib
import io
import json

import pytest
import yaml

from nxtform.cli import main
from nxtform.control.formation import load_formations
from nxtform.runtime.flight import FlightParts
from nxtform.scenario.random import make_mission


@pytest.mark.slow
@pytest.mark.parametrize("k", range(4))
def test_random_scenario_has_no_collision(tmp_path, k):
    mission = make_mission(k, seed=0, duration=45.0,
                           specs=load_formations("configs/formations.yaml"),
                           v_max=FlightParts.v_max or 0.35)
    path = tmp_path / "mission.yaml"
    path.write_text(yaml.safe_dump(mission, sort_keys=False))
    with contextlib.redirect_stdout(io.StringIO()):
        code = main(["fly", "--mission", str(path), "--dry-run", "--sim", "direct", "--fast",
                     "--quiet", "--seed", str(k), "--out", str(tmp_path / "run")])
    assert code == 0
    s = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert s["collisions"] == 0, s
    assert s["min_pair_distance_m"] > 0.18
