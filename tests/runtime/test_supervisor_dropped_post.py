"""Posts put down during the flight (a mission's `add_obstacle`) are seen by the supervisor
too, not only by the avoidance field: the look-ahead chooses a formation that passes them, and
the deadlock rule counts a reference on one as pinned, as for a post of the arena's own."""

import numpy as np

from nxtform.config import ArenaConfig
from nxtform.control.deadlock import pinned
from nxtform.control.formation import FormationSpec
from nxtform.control.reference import LinePath
from nxtform.runtime.supervisor import Supervisor

FORMATIONS = {"row": FormationSpec("row", "row", spacing_m=0.4),
              "column": FormationSpec("column", "column", spacing_m=0.4)}
# a strip 1.6 m wide: a row of three (slots at y = 1.1, 1.5, 1.9) fits it
STRIP = ArenaConfig(0.0, 0.6, 6.0, 2.2)


def _fly(sup: Supervisor, t: float, seconds: float) -> float:
    for _ in range(round(seconds / 0.1)):
        t += 0.1
        sup.update(t, sup.slots(t)[:, :3], np.ones(sup.n, dtype=bool))
    return t


def test_posts_put_down_ahead_of_a_row_make_the_look_ahead_choose_a_column():
    sup = Supervisor(LinePath((0.5, 1.5), 0.0, 0.2), FORMATIONS, "row", 3, STRIP,
                     preference=("row", "column"))
    t = _fly(sup, 0.0, 1.0)
    assert (sup.current, sup.scale) == ("row", 1.0)
    # two posts 1.5 m ahead: the outer slot's track at y = 1.9 can pass neither beside the
    # edge nor between them (a robot's centre needs its radius + 0.05 m from each)
    x = sup.slots(t)[0, 0] + 1.5
    sup.add_obstacle(x, 1.9, 0.1)
    sup.add_obstacle(x, 1.45, 0.1)
    refs = sup.references(t)
    refs[0, :2] = (x, 1.9)
    assert pinned(sup.deadlock.static, refs, sup.robot_radius)[0]  # in the rule's map
    t = _fly(sup, t, 1.0)
    assert sup.current == "column" and sup.scale < 1.0, (sup.current, sup.scale)
    assert sup.transitions[-1].detail.endswith("(look-ahead)")
