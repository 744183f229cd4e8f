"""Formations: slot lists for 2..10 robots, and rigid motion about the common centre."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from nxtform.config import ConfigError
from nxtform.control.formation import load_formations, min_slot_distance, slot_states
from nxtform.control.reference import TargetState

FORMATIONS = load_formations("configs/formations.yaml")


@pytest.mark.parametrize("name", sorted(FORMATIONS))
@pytest.mark.parametrize("n", range(2, 11))
def test_every_formation_gives_distinct_spaced_slots(name, n):
    spec = FORMATIONS[name]
    if spec.kind == "custom" and n > len(spec.slots):
        with pytest.raises(ConfigError, match="expected at least"):
            spec.slots_for(n)
        return
    slots = spec.slots_for(n)
    assert slots.shape == (n, 2)
    assert min_slot_distance(slots) >= 0.2 - 1e-9
    assert np.allclose(slots[0], slots[0])  # first slot defined


def test_shapes():
    assert np.allclose(FORMATIONS["column"].slots_for(3), [[0, 0], [-0.3, 0], [-0.6, 0]])
    assert np.allclose(FORMATIONS["row"].slots_for(3)[:, 1], [0.3, 0.0, -0.3])
    wedge = FORMATIONS["wedge"].slots_for(5)
    assert np.allclose(wedge, [[0, 0], [-0.3, 0.3], [-0.3, -0.3], [-0.6, 0.6], [-0.6, -0.6]])
    ech = FORMATIONS["echelon"].slots_for(3)
    assert np.allclose(ech, [[0, 0], [-0.3, -0.3], [-0.6, -0.6]])  # trails to the right


@given(
    st.floats(0.05, 0.4), st.floats(0.05, 1.0), st.booleans(),
    st.lists(st.tuples(st.floats(-1, 1), st.floats(-0.8, 0.8)), min_size=1, max_size=6),
)
def test_slots_turn_about_the_common_centre(v, w_abs, ccw, offsets):
    w = w_abs if ccw else -w_abs
    r_t = v / w_abs
    target = TargetState(0.4, -0.2, 0.7, v, w)
    slots = np.array(offsets)
    # Keep slots off the centre itself (their speed is zero there).
    side = 1.0 if ccw else -1.0
    centre = np.array([0.4 - side * r_t * math.sin(0.7), -0.2 + side * r_t * math.cos(0.7)])
    refs = slot_states(target, slots)
    r_i = np.linalg.norm(refs[:, :2] - centre, axis=1)
    keep = r_i > 1e-3
    # Every slot moves at w_t on a circle about the centre: v_i = |w_t| r_i, w_i = w_t,
    # heading tangent to that circle.
    assert np.allclose(refs[keep, 3], w_abs * r_i[keep], rtol=1e-9, atol=1e-12)
    assert np.allclose(refs[keep, 4], w)
    radial = refs[keep, :2] - centre
    tangent = np.stack([np.cos(refs[keep, 2]), np.sin(refs[keep, 2])], axis=1)
    assert np.allclose(np.sum(radial * tangent, axis=1), 0.0, atol=1e-9)


def test_straight_line_slots_run_parallel():
    refs = slot_states(TargetState(0, 0, 0.3, 0.2, 0.0), FORMATIONS["wedge"].slots_for(5))
    assert np.allclose(refs[:, 2], 0.3) and np.allclose(refs[:, 3], 0.2)


def test_formations_file_errors_name_file_and_key(tmp_path):
    bad = tmp_path / "f.yaml"
    bad.write_text("formations:\n  wedge: {kind: wedgie}\n")
    with pytest.raises(ConfigError, match=r"f\.yaml: formations\.wedge\.kind: expected one of"):
        load_formations(bad)
    bad.write_text("formations:\n  wedge: {kind: wedge, spacing: 0.3}\n")
    with pytest.raises(ConfigError, match=r"formations\.wedge\.spacing: unknown key"):
        load_formations(bad)
    bad.write_text("formations:\n  wedge: {kind: wedge, spacing_m: wide}\n")
    with pytest.raises(ConfigError, match=r"spacing_m: expected a number > 0.*'wide'"):
        load_formations(bad)
