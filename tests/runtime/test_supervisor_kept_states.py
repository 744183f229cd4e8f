"""What the supervisor keeps from one call to the next on a tick gives what computing it anew
gives, bit for bit: the loop's references (`tick_references`, the deadlock check's own when
they are for the same time and nothing has changed since), the path's state (`target`) and
the slots (`slots`), on the corridor arena with a robot held behind the wall (routes round
it, stalls and their resolutions) and the slot assignment changed on the way."""

from pathlib import Path

import numpy as np

from nxtform.config import load_arena
from nxtform.control.formation import load_formations
from nxtform.control.reference import WaypointPath
from nxtform.runtime.supervisor import Supervisor

ROOT = Path(__file__).resolve().parents[2]


def _supervisor(n: int) -> Supervisor:
    arena = load_arena(ROOT / "tests/scenario/missions/corridor_arena.yaml")
    formations = load_formations(ROOT / "configs/formations.yaml")
    path = WaypointPath([(0.4, 1.5), (3.35, 1.5), (3.35, 2.6)], 0.12)
    return Supervisor(path, formations, "wedge", n, arena, "column", 0.09)


def test_kept_references_target_and_slots_equal_fresh_ones():
    n, dt = 4, 1 / 30
    sup, fresh = _supervisor(n), _supervisor(n)
    rng = np.random.default_rng(3)
    valid = np.ones(n, dtype=bool)
    hits = routed = stalls = 0
    for k in range(int(40.0 / dt)):
        t = k * dt
        poses = sup.slots(t)[:, :3] + rng.normal(0.0, [0.01, 0.01, 0.05], (n, 3))
        poses[3] = (2.2, 0.6, 0.0)  # held behind the wall: routed, stalled, resolved
        if k == 300:
            sup.offsets[:] = sup.offsets[::-1].copy()  # as a re-plan would
            fresh.offsets[:] = fresh.offsets[::-1].copy()
        for s in (sup, fresh):
            s.update(t, poses, valid)
        hits += sup._watched_refs is not None and sup._watched_refs[0] == t
        refs = sup.tick_references(t)
        assert np.array_equal(refs, fresh.references(t))
        assert np.array_equal(sup.routed, fresh.routed)
        assert sup.target(t) == fresh.path.state(t)
        assert np.array_equal(sup.slots(t), fresh._slot_states(t))
        # once only: asked again, computed anew (and the same)
        assert np.array_equal(sup.tick_references(t), refs)
        routed += int(sup.routed.any())
        stalls += sum(tr.kind == "deadlock" and tr.t_start == t for tr in sup.transitions)
    assert hits > 1000 and routed > 100 and stalls > 0, (hits, routed, stalls)


def test_slots_hands_out_copies():
    """The kept slots are shared: a caller writing to what `slots` gave changes neither
    them nor the references."""
    sup = _supervisor(4)
    a = sup.slots(2.0)
    refs = sup.references(2.0)
    a[:] = 0.0
    assert not np.array_equal(sup.slots(2.0), a)
    assert np.array_equal(sup.references(2.0), refs)
