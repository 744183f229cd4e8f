"""tools/bench_agents.py runs end to end on short phases and its last line is the JSON with
command and pose ages, in process and through the agents. No figure is bounded here: they are
wall-clock figures of a shared machine (the bench's own subject)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
KEYS = ("cmd_age_p50_ms", "cmd_age_p99_ms", "pose_age_p50_ms", "pose_age_p99_ms")


@pytest.mark.slow
def test_the_bench_prints_command_and_pose_ages_in_its_last_json_line():
    env = {k: v for k, v in os.environ.items() if k != "NXTFORM_WORLD"}
    r = subprocess.run([sys.executable, "tools/bench_agents.py", "--seconds", "2",
                        "--pose-seconds", "2"], cwd=ROOT, env=env, capture_output=True,
                       text=True, timeout=180)
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert out["bench"] == "agents" and out["robots"] == 12 and out["rate_hz"] == 30.0
    for side in ("in_process", "through_agents"):
        fig = out[side]
        assert all(isinstance(fig[k], float) and fig[k] > 0 for k in KEYS), fig
        assert fig["pose_age_p50_ms"] <= fig["pose_age_p99_ms"]
        # both trackers found the robots standing in view, on frames of both paths
        assert fig["pose_seen"] > 0.9 and fig["pose_frames"] > 0, fig
        assert fig["sent"] > 0
    for k in KEYS:
        assert out[f"added_{k}"] == pytest.approx(out["through_agents"][k]
                                                  - out["in_process"][k], abs=2e-3)
    assert "pose_stale_dropped" in out["through_agents"]
