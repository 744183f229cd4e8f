"""12 mock robots flown through 2 brick agents on loopback (`fly --dry-run --fast --agents 2`,
held time: the world moves only once both agents have said what their links wrote): the agent
holding r7-r12 is SIGKILLed mid-run; its robots stop by the brick-side lease within 0.5 s of
world time (seen in the world's status, as tests/simlink/test_lockstep.py sees leases), the
controller drops them (its links to them down: not active), the other six re-form, and nobody
collides. Bounded waits; on held time a busy machine only makes it slower."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support import finish

from nxtform.scenario.wire import WorldInfo
from nxtform.simlink.world import world_request

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = Path(__file__).resolve().parent / "missions"
ROBOTS = 12
KILL_AFTER_S = 12.0  # of flight: the wedge formed
DURATION_S = 40.0  # the mission's


def _rows(csv: Path) -> int:
    return csv.read_text().count("\n") - 1 if csv.exists() else 0


def _driving(info: WorldInfo) -> np.ndarray:
    """Per robot (world order = the fleet's): any motor driven above its deadband."""
    return np.asarray(world_request(info, {"cmd": "status"})["driving"]).any(axis=1)


def _active_after(csv: Path, t_from: float) -> dict[str, list[bool]]:
    lines = csv.read_text().splitlines()
    head = lines[0].split(",")
    it, ir, ia = head.index("t"), head.index("robot"), head.index("active")
    out: dict[str, list[bool]] = {}
    for line in lines[1:]:
        f = line.split(",")
        if float(f[it]) >= t_from:
            out.setdefault(f[ir], []).append(f[ia] in ("1", "True", "true"))
    return out


@pytest.mark.slow
def test_twelve_robots_over_two_agents_lose_one_agent_and_fly_on(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "nxtform", "fly", "--dry-run", "--fast", "--agents", "2",
         "--mission",
         str(MISSIONS / "twelve.yaml"), "--formations", str(MISSIONS / "formations.yaml"),
         "--seed", "3", "--quiet", "--out", str(out)],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t_end = time.monotonic() + 180
        while _rows(out / "telemetry.csv") < ROBOTS * 30 * KILL_AFTER_S:
            assert proc.poll() is None, proc.communicate()[1][-3000:]
            assert time.monotonic() < t_end, "nxtform did not fly through its agents"
            time.sleep(0.1)
        info = WorldInfo.load(out / "world.json")
        agents = json.loads((out / "agents.json").read_text())["agents"]
        victim = next(a for a in agents if "r12" in a["robots"])
        held = [int(r[1:]) - 1 for r in victim["robots"]]
        others = [i for i in range(ROBOTS) if i not in held]
        assert len(held) == 6
        st = world_request(info, {"cmd": "status"})
        assert st["lockstep"] and np.asarray(st["driving"])[held].any()
        t_kill_ns = int(st["t_ns"])  # world time, held: it moves only as the controller steps
        os.kill(victim["pid"], signal.SIGKILL)
        stopped_ns = None
        t_wall_end = time.monotonic() + 30.0
        while time.monotonic() < t_wall_end:
            st = world_request(info, {"cmd": "status"})
            if not np.asarray(st["driving"])[held].any():
                stopped_ns = int(st["t_ns"])
                break
            assert int(st["t_ns"]) - t_kill_ns < 3_000_000_000, "still driven 3 s after"
            time.sleep(0.005)
        assert stopped_ns is not None, "the world did not move on after the SIGKILL"
        stopped_s = (stopped_ns - t_kill_ns) / 1e9
        print(f"SIGKILL of {victim['name']} -> its 6 robots idle {stopped_s:.3f} s of world "
              "time later")
        assert stopped_s < 0.5
        # nobody braked them: the lease ran out on ordinary commands
        st = world_request(info, {"cmd": "status"})
        assert any(st["last_set"][f"r{i + 1}"][p]["power"] != 0 for i in held
                   for p in st["last_set"][f"r{i + 1}"])
        t_kill_run = max(0.0, _last_t(out / "telemetry.csv"))
        # the others fly on
        seen_driving = False
        for _ in range(500):
            if _driving(info)[others].any():
                seen_driving = True
                break
            time.sleep(0.02)
        assert seen_driving, "the other agent's robots stopped too"
        code, err = finish(proc, DURATION_S + 60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert code == 0, err[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["status"] == "completed"
    assert s["collisions"] == 0, s.get("world")
    assert s["agents"]["exit_codes"][victim["name"]] == -signal.SIGKILL
    for i in held:  # dropped: their agent is gone, their links down
        assert s["links"][f"r{i + 1}"]["agent"]["alive"] is False
    active = _active_after(out / "telemetry.csv", t_kill_run + 1.0)
    for i in held:
        assert not any(active[f"r{i + 1}"]), f"r{i + 1} still in the formation"
    for i in others:
        assert all(active[f"r{i + 1}"][-30:]), f"r{i + 1} not in the formation at the end"
    # the six left re-formed: a recovery that settled
    assert any(d is not None for d in s["recovery_time_s"]), s["recovery_time_s"]
    err_end = _slot_error_end(out / "telemetry.csv", [f"r{i + 1}" for i in others])
    assert err_end < 0.10, err_end


def _last_t(csv: Path) -> float:
    last = csv.read_text().splitlines()[-1].split(",")
    return float(last[0])


def _slot_error_end(csv: Path, names: list[str]) -> float:
    """The worst of `names`' median slot error over the last 3 s of the run (m)."""
    lines = csv.read_text().splitlines()
    head = lines[0].split(",")
    it, ir, ie = head.index("t"), head.index("robot"), head.index("e_slot")
    rows = [line.split(",") for line in lines[1:]]
    t_last = float(rows[-1][it])
    worst = 0.0
    for n in names:
        e = [float(r[ie]) for r in rows if r[ir] == n and float(r[it]) > t_last - 3.0
             and r[ie] not in ("", "nan")]
        worst = max(worst, float(np.median(e)) if e else 1.0)
    return worst
