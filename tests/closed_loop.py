"""One tick of a small team flown as `Flight.tick` flies it, on held time, for the avoidance
tests that build a standoff by hand: supervisor references -> law -> avoidance field ->
saturation -> safety filter -> the robots moved by their commands."""

from __future__ import annotations

import numpy as np

from nxtform.control.tracking import VectorFieldController
from nxtform.drive.diffdrive import DriveBases
from nxtform.geometry import Array, integrate_unicycle
from nxtform.runtime.avoidance_stage import AvoidanceStage
from nxtform.runtime.supervisor import Supervisor

WHEEL_MAX_RAD_S = 15.0  # the saturation's wheel limit, as for the fleet's motors
V_MAX_M_S = 0.35


def flight_tick(sup: Supervisor, ctrl: VectorFieldController, stage: AvoidanceStage,
                bases: DriveBases, pose: Array, valid: Array, t: float, dt: float
                ) -> tuple[Array, Array, Array]:
    """The poses `dt` later, the turn rates sent and which robots the filter held."""
    sup.update(t, pose, valid)
    out = ctrl.compute(pose, sup.references(t), dt=dt)
    v, w = stage.steer(pose, out, valid)
    v, w, _ = bases.saturate(v, w, np.full(len(pose), WHEEL_MAX_RAD_S), V_MAX_M_S)
    v, w, held = stage.guard(pose, v, w, valid, sup.priority)
    return integrate_unicycle(pose, v, w, dt), w, held
