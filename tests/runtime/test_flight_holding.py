"""A flown mission's summary splits the formation RMS by state: the loop records, every tick,
which robots hold their slots (`Supervisor.holding`), so a robot re-joining after a loss is
counted apart from the team's tracking (docs/telemetry.md)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_loss_recovery_splits_the_rms_into_holding_and_off_slot(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run(
        [sys.executable, "-m", "nxtform", "fly", "--mission",
         str(ROOT / "configs/missions/loss_recovery.yaml"), "--dry-run", "--fast", "--sim",
         "direct", "--seed", "1", "--quiet", "--out", str(out)],
        cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    holding, off, whole = (s["formation_rms_holding_m"], s["formation_rms_off_slot_m"],
                           s["formation_rms_m"])
    # r3 comes back at 40 s far from its slot: off its slot while it re-joins, the rest hold
    assert off is not None and holding < whole < off
    assert holding < 0.01
