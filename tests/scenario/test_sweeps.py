"""tools/scenarios.py's sweeps: the same figures however many workers fly them, one failing
mission a line of its own, and the hard family's draws flyable and apart from the classic."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from nxtform.control.formation import load_formations, slot_states
from nxtform.scenario.random import (
    HARD_KINDS,
    draw_mission,
    is_hard,
    make_hard_mission,
    make_mission,
    mission_path,
    refusal,
)

SPECS = load_formations("configs/formations.yaml")
TOOL = Path(__file__).resolve().parents[2] / "tools" / "scenarios.py"


def _sweep(jobs: int, tmp_path: Path) -> tuple[list[str], dict]:
    proc = subprocess.run(
        [sys.executable, str(TOOL), "--count", "4", "--duration", "30", "--hard-every", "2",
         "--jobs", str(jobs), "--keep", str(tmp_path / f"jobs{jobs}")],
        capture_output=True, text=True, timeout=300, check=True)
    figures = json.loads(proc.stdout.strip().splitlines()[-1])
    figures.pop("wall_s")
    return proc.stderr.strip().splitlines(), figures


@pytest.mark.slow
def test_two_workers_give_the_lines_and_figures_of_one(tmp_path):
    lines_1, figures_1 = _sweep(1, tmp_path)
    lines_2, figures_2 = _sweep(2, tmp_path)
    assert len(lines_1) == 4 and [line.split()[0] for line in lines_1] == ["0", "1", "2", "3"]
    assert lines_2 == lines_1
    assert figures_2 == figures_1
    assert figures_1["runs"] == 4 and figures_1["hard"] == 2 and figures_1["errors"] == 0


def test_a_failing_mission_is_its_own_line(tmp_path, monkeypatch):
    monkeypatch.syspath_prepend(str(TOOL.parent))
    import scenarios  # the tool, from tools/

    bad = dict(make_mission(0, 0, 30.0, SPECS, 0.35), formation="no-such-formation")
    outcome = scenarios.fly_job((7, bad, tmp_path / "007", 7, "direct"))
    assert outcome["k"] == 7 and "exited 2" in outcome["error"], outcome
    line, stuck = scenarios.mission_line(7, "scenario-7", outcome)
    assert line.split()[:3] == ["7", "scenario-7", "ERROR"] and not stuck


def test_classic_draw_is_unchanged_by_the_hard_family():
    # Pinned from the draw before the hard family existed: old sweeps' figures stay comparable.
    pinned = [(5, "diamond", "circle", 2, 0), (4, "diamond", "figure8", 4, 1),
              (5, "diamond", "circle", 1, 2), (4, "diamond", "figure8", 4, 3)]
    for k, (robots, formation, path, events, posts) in enumerate(pinned):
        m = make_mission(k, 0, 60.0, SPECS, 0.35)
        assert (m["robots"], m["formation"], m["path"], len(m["events"]),
                len(m["arena"]["obstacles"])) == (robots, formation, path, events, posts)
    for k in (0, 2, 4):
        assert draw_mission(k, 3, 60.0, SPECS, 0.35, hard_every=2)[0] == make_mission(
            k, 3, 60.0, SPECS, 0.35)
    assert [is_hard(k, 3) for k in range(6)] == [False, False, True, False, False, True]
    assert not any(is_hard(k, 0) for k in range(6))


def test_hard_draws_are_flyable_and_cover_the_family():
    kinds, robots, double_losses = set(), set(), 0
    for k in range(30):
        m, redrawn = make_hard_mission(k, 0, 60.0, SPECS, 0.35)
        assert refusal(m, SPECS) is None, m
        # The robots are put down by their starting slots: those are in the arena.
        start = slot_states(mission_path(m).state(0.0), SPECS[m["formation"]].slots_for(
            m["robots"]))[:, :2]
        assert (start > 0.2).all() and (start < [3.8, 2.8]).all(), (k, start)
        kinds.add(m["name"].split("-")[-1])
        robots.add(m["robots"])
        losses = [e for e in m["events"] if "lose" in e]
        if len(losses) == 2:
            double_losses += 1
            assert losses[0]["at_s"] == losses[1]["at_s"] and losses[0] != losses[1]
        assert redrawn.refused >= 0 and redrawn.too_fast >= 0
    assert kinds == set(HARD_KINDS)
    assert min(robots) == 3 and max(robots) == 8
    assert double_losses >= 5


def test_refusal_says_why_a_mission_cannot_be_flown():
    # A row of 8 on a big circle with no other formation allowed: its slots leave the arena.
    m = {"name": "wide", "robots": 8, "formation": "line_abreast", "formations": [],
         "duration_s": 60.0, "corridor_formation": "line_abreast",
         "path": {"kind": "circle", "centre": [2.0, 1.5], "radius_m": 1.2},
         "arena": {"bounds": {"min": [0.0, 0.0], "max": [4.0, 3.0]}}, "events": []}
    assert "none of line_abreast fits" in (refusal(m, SPECS) or "")
    assert refusal(make_mission(0, 0, 60.0, SPECS, 0.35), SPECS) is None


def test_unsettled_counts_only_what_had_time_to_settle(monkeypatch):
    # A transition still settling at the end is unsettled only if it began 20 s (the window)
    # or more before the end; one begun later is open at the end, counted apart.
    monkeypatch.syspath_prepend(str(TOOL.parent))
    import scenarios

    s = {"duration_s": 60.0,
         "switch_time_s": [5.0, None, None], "formation_switches": [
             {"t_s": 3.0}, {"t_s": 30.0}, {"t_s": 45.0}],
         "recovery_time_s": [None], "recoveries": [{"t_s": 39.9}],
         "rejoin_time_s": [None, 2.0], "rejoins": [{"t_s": 50.0}, {"t_s": 55.0}]}
    assert scenarios.OPEN_WINDOW_S == 20.0
    assert scenarios.unsettled_figures([s]) == {
        "switches_unsettled": 1, "switches_open_at_end": 1,
        "recoveries_unsettled": 1, "recoveries_open_at_end": 0,
        "rejoins_unsettled": 0, "rejoins_open_at_end": 1}
    # a summary without start times (older runs): every None is unsettled
    old = {"duration_s": 60.0, "switch_time_s": [None], "recovery_time_s": []}
    assert scenarios.unsettled_figures([old])["switches_unsettled"] == 1


def _telemetry(path: Path, errors: dict[str, list[float]], active: dict[str, list[int]],
               dt: float = 0.5) -> Path:
    """A telemetry.csv with only the columns the stall judge reads, a row per robot per tick."""
    ticks = len(next(iter(errors.values())))
    lines = ["t,robot,active,e_slot"]
    for k in range(ticks):
        lines += [f"{k * dt:.4f},{name},{active[name][k]},{errors[name][k]}" for name in errors]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_stall_is_judged_on_the_truth_until_the_robot_gets_closer(tmp_path, monkeypatch):
    # r1 is 30 cm off at 1 s and creeps closer, 5 cm closer at 3.5 s: a 2.5 s stall. r2 stands
    # 50 cm off from the start and leaves the formation (inactive) at 4 s: freed then, 4 s.
    monkeypatch.syspath_prepend(str(TOOL.parent))
    import scenarios

    r1 = [0.01] * 2 + [0.30, 0.29, 0.28, 0.27, 0.26, 0.24] + [0.0] * 12
    r2 = [0.50] * 20
    act2 = [1] * 8 + [0] * 12
    path = _telemetry(tmp_path / "telemetry.csv", {"r1": r1, "r2": r2},
                      {"r1": [1] * 20, "r2": act2})
    assert scenarios.longest_stall(path) == {"s": 4.0, "robot": "r2", "t_s": 0.0,
                                              "to_end": False, "to_end_s": 0.0,
                                              "freed_s": 4.0}
    # then r1 stands 40 cm off from 10 s to the run's end at 30 s: never freed
    r1 += [0.40] * 41
    path = _telemetry(tmp_path / "telemetry.csv", {"r1": r1, "r2": r2 + [0.5] * 41},
                      {"r1": [1] * 61, "r2": act2 + [0] * 41})
    assert scenarios.longest_stall(path) == {"s": 20.0, "robot": "r1", "t_s": 10.0,
                                              "to_end": True, "to_end_s": 20.0,
                                              "freed_s": 4.0}
    # a run that never stalled
    path = _telemetry(tmp_path / "telemetry.csv", {"r1": [0.09, 0.04, 0.0]}, {"r1": [1, 1, 1]})
    assert scenarios.longest_stall(path) == {"s": 0.0, "robot": None, "t_s": None,
                                              "to_end": False, "to_end_s": 0.0,
                                              "freed_s": 0.0}
    # a run that flew no tick
    (tmp_path / "empty.csv").write_text("t,robot,active,e_slot\n")
    assert scenarios.longest_stall(tmp_path / "empty.csv")["s"] == 0.0


def test_a_run_that_never_settled_is_marked_and_counted(monkeypatch):
    """A run whose team never settled (its RMS is over the whole flight, reshuffles and all)
    says NOT-SETTLED on its line and counts in `runs_not_settled`, beside the RMS's p90 and
    largest: a median alone hid the edge missions' 30-38 cm."""
    monkeypatch.syspath_prepend(str(TOOL.parent))
    import scenarios

    from nxtform.scenario.random import Redrawn

    def summary(rms: float, settled: bool) -> dict:
        return {"mission": "m", "robots": 4, "formation": "wedge", "collisions": 0,
                "min_pair_distance_m": 0.25, "min_obstacle_clearance_m": None,
                "formation_rms_m": rms, "settled": settled, "duration_s": 60.0,
                "formation_rms_holding_m": 0.009 if settled else 0.011,
                "switch_time_s": [], "recovery_time_s": [],
                "closest_to_slots_after_last_event_m": 0.01}

    stall = {"s": 0.0, "robot": None, "t_s": 0.0, "to_end_s": 0.0, "freed_s": 0.0}
    runs = [summary(0.01 * i, True) for i in range(1, 10)] + [summary(0.316, False)]
    rows = []
    for s in runs:
        line, stuck = scenarios.mission_line(1, "m", {"summary": s, "stall": stall})
        assert line.endswith("NOT-SETTLED") == (not s["settled"]) and not stuck
        rows.append((s, stuck, stall))
    got = scenarios.figures(rows, 0, 0, Redrawn())
    assert got["runs_not_settled"] == 1
    assert got["formation_rms_m_median"] == 0.055 and got["formation_rms_m_max"] == 0.316
    assert 0.09 <= got["formation_rms_m_p90"] <= 0.316
    assert got["formation_rms_holding_m_median"] == 0.009
    assert got["formation_rms_holding_m_max"] == 0.011
    assert " rms 31.6 cm hold 1.1 cm " in line
