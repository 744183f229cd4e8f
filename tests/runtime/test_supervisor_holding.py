"""Which robots hold their slots (Supervisor.holding) and the formation RMS over them
(report.holding_rms): a state, re-joining, re-forming or pinned robots apart, not an error
threshold."""

import numpy as np

from nxtform.control.formation import FormationSpec
from nxtform.control.reference import LinePath
from nxtform.runtime.report import RunRecorder, formation_summary
from nxtform.runtime.supervisor import Supervisor

ROW = {"row": FormationSpec("row", "row", spacing_m=0.4)}


def test_a_robot_taken_back_is_not_holding_until_the_team_settles():
    sup = Supervisor(LinePath((0.5, 1.5), 0.0, 0.1), ROW, "row", 3, None)
    valid = np.ones(3, dtype=bool)
    t, dt = 0.0, 0.1
    sup.update(t, sup.slots(t)[:, :3], valid)
    assert sup.holding.tolist() == [True, True, True]
    lost = valid.copy()
    lost[2] = False
    while t < 2.0:  # robot 2 unseen: dropped
        t += dt
        sup.update(t, sup.slots(t)[:, :3], lost)
    assert sup.holding.tolist() == [True, True, False]
    away = sup.slots(t)[:, :3]
    away[2, :2] += 1.0  # seen again 1 m off its slot: taken back after rejoin_after_s
    while t < 4.0:
        t += dt
        poses = sup.slots(t)[:, :3]
        poses[2, :2] += 1.0
        sup.update(t, poses, valid)
    assert sup.present[2] and not sup.holding[2] and sup.holding[:2].all()
    t += dt
    sup.update(t, sup.slots(t)[:, :3], valid)  # on its slot: the team settles
    assert sup.holding.all()


def test_robots_sent_to_new_slots_by_a_switch_re_form_until_each_is_on_its_own():
    """After a switch each robot is re-forming, not holding, until it is within the settle
    tolerance of its new slot: its error is the reshuffle, not the formation's tracking. A
    robot on its slot holds again while another is still on its way."""
    shapes = {**ROW, "column": FormationSpec("column", "column", spacing_m=0.4)}
    sup = Supervisor(LinePath((0.5, 1.5), 0.0, 0.1), shapes, "row", 3, None)
    valid = np.ones(3, dtype=bool)
    t, dt = 0.0, 0.1
    sup.update(t, sup.slots(t)[:, :3], valid)
    assert sup.holding.all()
    row = sup.slots(t)[:, :3]
    sup.switch("column")
    t += dt
    sup.update(t, row, valid)  # the robots where the row had them
    assert sup.current == "column" and not sup.holding.any()
    on_new = sup.slots(t)[:, :3]
    moved = np.hypot(*(on_new[:, :2] - row[:, :2]).T) > 0.02
    assert moved.sum() >= 2  # a real reshuffle
    first = int(np.nonzero(moved)[0][0])
    poses = row.copy()
    poses[first] = on_new[first]
    t += dt
    sup.update(t, poses, valid)  # one robot on its new slot, the others where they were
    assert sup.holding[first] and not sup.holding[moved & (np.arange(3) != first)].any()
    t += dt
    sup.update(t, sup.slots(t)[:, :3], valid)  # all on their slots: the switch settles
    assert sup.holding.all() and sup.transitions[-1].t_done == t


def test_formation_rms_over_holding_robots_is_apart_from_the_others():
    rec = RunRecorder(["a", "b"])
    for k in range(20):
        slots = np.array([[k * 0.1, 0.0], [k * 0.1, 0.4]])
        poses = np.column_stack([slots + np.array([[0.0, 0.01], [0.0, 0.5]]), np.zeros(2)])
        rec.add(k * 0.1, poses, slots, (0.0, 0.0), np.ones(2, dtype=bool), np.ones(2),
                holding=np.array([True, False]))
    s = formation_summary(rec)
    assert np.isclose(s["formation_rms_holding_m"], 0.01)
    assert np.isclose(s["formation_rms_off_slot_m"], 0.5)
    assert s["formation_rms_m"] > 0.3  # both robots, as before
    # a loop that does not record the state: no split figures
    old = RunRecorder(["a"])
    old.add(0.0, np.zeros((1, 3)), np.zeros((1, 2)), (0.0, 0.0), np.ones(1, bool), np.ones(1))
    assert "formation_rms_holding_m" not in formation_summary(old)
