"""A robot whose brick is unreachable (marker still in view) leaves the formation, and returns."""

import numpy as np

from hw_mock.direct import DirectMotors, TruthSensor
from hw_mock.world import RobotBody, World
from nxtform.clocks import SimClock
from nxtform.control.formation import load_formations, slot_states
from nxtform.control.reference import CirclePath
from nxtform.control.tracking import VectorFieldController
from nxtform.drive.diffdrive import DriveBases, MotorCalibration
from nxtform.runtime.flight import Flight, FlightParts
from nxtform.runtime.loop import FixedRateLoop
from nxtform.runtime.supervisor import Supervisor


def test_brick_down_drops_the_robot_and_takes_it_back():
    formations = load_formations("configs/formations.yaml")
    path = CirclePath((2.0, 1.5), 0.9, 0.12)
    n = 4
    starts = slot_states(path.state(0.0), formations["wedge"].slots_for(n))[:, :3]
    world = World([RobotBody(f"r{i}") for i in range(n)], starts, seed=2)
    clock = SimClock(0.0, on_advance=world.advance_to)
    sup = Supervisor(path, formations, "wedge", n)
    parts = FlightParts(
        supervisor=sup, controller=VectorFieldController(),
        bases=DriveBases(np.full(n, 0.028), np.full(n, 0.12)),
        motors=MotorCalibration.nominal(n),
        source=TruthSensor(world, 0.001, 0.003, 0.05, seed=2), sink=DirectMotors(world),
    )
    flight = Flight(parts, [f"r{i}" for i in range(n)], 0.0)

    def run_until(t_end):
        FixedRateLoop(30.0, clock).run(flight.tick, t_end - clock.now())

    run_until(5.0)
    assert sup.present.all()
    world.set_enabled(2, False)  # brick off; the camera still sees its marker
    run_until(15.0)
    assert not sup.present[2] and sup.present[[0, 1, 3]].all()
    assert any(tr.kind == "recovery" for tr in sup.transitions)
    world.set_enabled(2, True)
    run_until(25.0)
    assert sup.present.all()
