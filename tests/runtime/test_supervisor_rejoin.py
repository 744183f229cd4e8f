"""A robot taken back enters its slot from behind (Supervisor(rejoin_from_behind=True)): its
reference is a point of its slot's track behind the team, which moves with the team until the
robot is there and then catches up at the re-join speed (held time, the supervisor alone)."""

import numpy as np
import pytest

from nxtform.control.formation import FormationSpec
from nxtform.control.reference import LinePath
from nxtform.runtime.supervisor import Supervisor

COLUMN = {"column": FormationSpec("column", "column", spacing_m=0.3)}
V = 0.1


def test_a_robot_taken_back_enters_from_behind_at_the_rejoin_speed():
    path = LinePath((0.5, 1.5), 0.0, V)  # east along y = 1.5
    sup = Supervisor(path, COLUMN, "column", 3, None, rejoin_from_behind=True)
    t, dt = 0.0, 0.1
    valid = np.ones(3, dtype=bool)
    lost = np.array([True, True, False])
    while t < 20.0:  # lost at 1 s; the track behind the team is 2 m long by now
        sup.update(t, sup.slots(t)[:, :3], valid if t < 1.0 else lost)
        t += dt
    assert not sup.present[2]
    # seen again 0.5 m beside the team's head: taken back after rejoin_after_s
    while not sup.present[2]:
        poses = sup.slots(t)[:, :3]
        poses[2, :2] = poses[0, :2] + [0.0, 0.5]
        sup.update(t, poses, valid)
        t += dt
    ref, slot = sup.references(t), sup.slots(t)
    rear = slot[sup.present, 0].min()
    # its reference: on its own track (y = 1.5), behind the team's last slot by entry_m (one
    # tick after it was set: the slots and the entry point have moved on a tick)
    assert ref[2, 1] == pytest.approx(1.5) and ref[2, 0] <= rear - sup.entry_m + 0.03
    # while the robot is away, the entry point moves with the team (the lag is held)
    gap = slot[2, 0] - ref[2, 0]
    for _ in range(20):
        poses = sup.slots(t)[:, :3]
        poses[2, :2] = poses[0, :2] + [0.0, 0.5]
        sup.update(t, poses, valid)
        t += dt
    ref, slot = sup.references(t), sup.slots(t)
    assert slot[2, 0] - ref[2, 0] == pytest.approx(gap, abs=V * dt)
    assert ref[2, 3] == pytest.approx(V)
    # at the entry point, the reference catches up along the track at the re-join speed
    poses = sup.slots(t)[:, :3]
    poses[2, :2] = ref[2, :2]
    sup.update(t, poses, valid)
    t += dt
    ref = sup.references(t)
    assert ref[2, 3] == pytest.approx(sup.rejoin_speed_m_s)
    # and is the slot again once the lag is made up
    t_catch = t + gap / (sup.rejoin_speed_m_s - V) + 0.5
    while t < t_catch:
        poses = sup.slots(t)[:, :3]
        poses[2, :2] = sup.references(t)[2, :2]
        sup.update(t, poses, valid)
        t += dt
    assert np.allclose(sup.references(t)[2], sup.slots(t)[2])


def test_on_by_default_and_off_a_robot_taken_back_heads_for_its_slot():
    path = LinePath((0.5, 1.5), 0.0, V)
    assert Supervisor(path, COLUMN, "column", 3, None).rejoin_from_behind
    sup = Supervisor(path, COLUMN, "column", 3, None, rejoin_from_behind=False)
    t, dt = 0.0, 0.1
    valid = np.ones(3, dtype=bool)
    lost = np.array([True, True, False])
    while t < 20.0:
        sup.update(t, sup.slots(t)[:, :3], valid if t < 1.0 else lost)
        t += dt
    while not sup.present[2]:
        poses = sup.slots(t)[:, :3]
        poses[2, :2] = poses[0, :2] + [0.0, 0.5]  # beside the head: through the team
        sup.update(t, poses, valid)
        t += dt
    assert np.allclose(sup.references(t)[2], sup.slots(t)[2])
