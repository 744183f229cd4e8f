"""The brick-side dead man: a tacho-limit lease kept ahead of every motor (docs/nxt_protocol.md).

UPDATE_RESET_COUNT (0x21) zeroes a motor's TachoCount and its tacho-limit target; a
SETOUTPUTSTATE with limit L right after it leaves the motor L degrees to run from where it is. L is
the distance the commanded power is expected to cover in `lease_s`, so a motor whose host falls
silent coasts to a stop about `lease_s` later. Between two such anchors a command only extends
the lease: a non-zero limit *adds* to the running target, so SETOUTPUTSTATE alone with the
degrees expected since the previous command keeps the target `lease_s` ahead. Anchoring on
every command would cost two telegrams per motor and, since the two land in different
milliseconds over Bluetooth, a few ms of coasting each time (the motor reaches its zeroed target).
nxt-python 3.5.1 knows the opcode
(`Opcode.DIRECT_UPDATE_RESET_COUNT`) but has no Brick method for it: it is sent by
`nxtform.drive.nxt_adapter.LeasedBrick.update_reset_count`, the one place that uses nxt-python's
private API (nxt-python is pinned).
"""

from __future__ import annotations

from dataclasses import dataclass

import nxt.error
from nxt.telegram import CODES

from nxtform.drive.nxt_adapter import LeasedBrick
from nxtform.nominal import NOMINAL_MOTOR

UNKNOWN_OPCODE = CODES[0xBE]  # the exception instance nxt-python raises for status 0xBE


@dataclass(frozen=True)
class LeaseModel:
    """Expected shaft speed from power (nominal NXT motor, ~170 rpm at 100) and lease bounds."""

    dps_per_power: float = NOMINAL_MOTOR.lease_dps_per_power
    deadband_power: float = NOMINAL_MOTOR.deadband_power
    min_deg: int = 10
    max_deg: int = 3600

    def degrees(self, power: int, lease_s: float) -> int:
        """Tacho limit for one command: expected degrees in `lease_s`, at least `min_deg`."""
        speed = self.dps_per_power * max(abs(power) - self.deadband_power, 0.0)
        return int(min(self.max_deg, max(self.min_deg, round(speed * lease_s))))

    def extension(self, power: int, dt_s: float) -> int:
        """Degrees to add to a running lease for `dt_s` more of `power` (at least 1: a limit of
        0 would mean "run forever")."""
        speed = self.dps_per_power * max(abs(power) - self.deadband_power, 0.0)
        return int(min(self.max_deg, max(1, round(speed * dt_s))))


def probe_reset_count(brick: LeasedBrick, port: int) -> bool:
    """Send UPDATE_RESET_COUNT with a reply: True if the firmware knows it, False on 0xBE."""
    try:
        brick.update_reset_count(port, reply=True)
    except nxt.error.DirectProtocolError as exc:
        if exc is UNKNOWN_OPCODE:
            return False
        raise
    return True
