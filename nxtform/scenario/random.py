"""Seeded random missions: a team, a path, a formation, posts and a timeline of events.

Scenario k of a seed is always the same mission (`make_mission`), as a mapping in the format of
configs/missions/*.yaml, for the sweeps of tools/scenarios.py and their sample in CI.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from nxtform.control.formation import FormationSpec, slot_states
from nxtform.control.reference import default_path

FORMATIONS = ("wedge", "column", "row", "diamond", "echelon")
ARENA = {"bounds": {"min": [0.0, 0.0], "max": [4.0, 3.0]}}


def _posts(
    rng: np.random.Generator, path_kind: str, count: int, start_slots: np.ndarray
) -> list[dict[str, Any]]:
    """Posts near the target's path, kept 0.4 m clear of where the team starts."""
    path = default_path(path_kind, (2.0, 1.5))
    posts: list[dict[str, Any]] = []
    for t in rng.uniform(12.0, 50.0, count):
        s = path.state(float(t))
        off = rng.uniform(-0.5, 0.5)
        x, y = s.x - off * math.sin(s.theta), s.y + off * math.cos(s.theta)
        near_start = np.hypot(start_slots[:, 0] - x, start_slots[:, 1] - y).min() < 0.4
        if 0.2 < x < 3.8 and 0.2 < y < 2.8 and not near_start:
            posts.append({"centre": [round(x, 3), round(y, 3)],
                          "radius_m": round(float(rng.uniform(0.05, 0.09)), 3)})
    return posts


def feasible(path_kind: str, formation: str, robots: int, duration: float,
             specs: dict[str, FormationSpec], v_max: float) -> bool:
    """A formation the team can fly on that path: slots slower than 80 % of the robots' top
    speed `v_max` and inside the arena with a robot's radius to spare, all along the path."""
    path = default_path(path_kind, (2.0, 1.5))
    slots = specs[formation].slots_for(robots)
    for t in np.linspace(0.0, duration, 120):
        refs = slot_states(path.state(float(t)), slots)
        if refs[:, 3].max() > 0.8 * v_max:
            return False
        if (refs[:, 0].min() < 0.12 or refs[:, 0].max() > 3.88
                or refs[:, 1].min() < 0.12 or refs[:, 1].max() > 2.88):
            return False
    return True


def make_mission(k: int, seed: int, duration: float, specs: dict[str, FormationSpec],
                 v_max: float) -> dict[str, Any]:
    """Scenario k as a mission mapping (what configs/missions/*.yaml hold), drawn from
    (seed, k); `specs` the formations, `v_max` the robots' top speed (m/s)."""
    rng = np.random.default_rng([seed, k])
    robots = int(rng.integers(3, 6))
    path_kind = str(rng.choice(["circle", "circle", "figure8"]))
    # Formations the team can fly there (a 5-robot echelon on a 0.9 m circle cannot: its far
    # end would need more than the robots' top speed and leave the arena).
    choices = [f for f in FORMATIONS if feasible(path_kind, f, robots, duration, specs, v_max)]
    formation = str(rng.choice(choices))
    events: list[dict[str, Any]] = []
    for t in sorted(rng.uniform(10.0, duration * 0.6, int(rng.integers(1, 3)))):
        events.append({"at_s": round(float(t), 1), "switch": str(rng.choice(choices))})
    if k % 2 == 1:
        lost = f"r{int(rng.integers(1, robots + 1))}"
        t_lose = float(rng.uniform(12.0, duration * 0.45))
        events.append({"at_s": round(t_lose, 1), "lose": lost})
        events.append({"at_s": round(t_lose + float(rng.uniform(8.0, 14.0)), 1),
                       "restore": lost})
    start = slot_states(default_path(path_kind, (2.0, 1.5)).state(0.0),
                        specs[formation].slots_for(robots))
    arena = dict(ARENA, obstacles=_posts(rng, path_kind, int(rng.integers(1, 4)), start))
    return {
        "name": f"scenario-{k}", "robots": robots, "formation": formation,
        "duration_s": duration, "path": path_kind, "arena": arena,
        "events": sorted(events, key=lambda e: e["at_s"]),
    }
