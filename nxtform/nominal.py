"""The nominal NXT motor, in one place: every model, default and bound derived from it.

An NXT motor turns about 170 rpm unloaded at 9 V and full power, roughly linear in power above
a deadband: 11 deg/s per power unit above 8. Each use below takes the figure it needs and says
why it differs where it does (as Robotarium keeps a robot's constants in one class).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class NominalMotor:
    """Shaft speed (deg/s) = gain * (|power| - deadband) above the deadband, 0 below."""

    # The simulated world's motors (`hw_mock.world.MotorModel`, each drawn around it) and the
    # driver's calibration before `nxtform calibrate motors` (`MotorCalibration.nominal`).
    gain_dps_per_power: float = 11.0
    deadband_power: float = 8.0
    # First-order response of the shaft speed to a power step (the simulated world).
    lag_s: float = 0.06
    # The brick-side lease's speed model: deliberately below the gain, so that a lease is a
    # little short rather than long for a motor slower than nominal (docs/driver.md).
    lease_dps_per_power: float = 10.0
    # The motor sweep's room check: an upper bound on any motor of the fleet (no deadband).
    room_dps_per_power: float = 13.0


NOMINAL_MOTOR = NominalMotor()


# The top speed the flight commands a robot (m/s): the nominal motor at about 70 % of full power
# on the fleet's 2.8 cm wheels, leaving power in hand for turning and for a weak battery.
V_MAX_M_S = 0.35
