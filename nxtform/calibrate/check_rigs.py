"""The first-flight check's rig in the lab: the camera device and the fleet's bricks.

Its dry run's rig is the calibration dry runs' held world (`nxtform.calibrate.held_rig`), with
the mistakes to build in handed to the world as its `--wiring`.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Iterator

from nxtform.calibrate.first_flight import CheckPlan
from nxtform.calibrate.motor_sweep import Rig
from nxtform.config import FleetConfig
from nxtform.drive.nxt_link import LinkSet, default_connector
from nxtform.vision.calibration import CameraCalibration
from nxtform.vision.tracker import Tracker

# How long the links get to come up in the lab (wall time); a link still down then is a robot
# with "no link".
HARDWARE_CONNECT_S = 15.0


@contextlib.contextmanager
def hardware_check_rig(fleet: FleetConfig, calib: CameraCalibration, plan: CheckPlan,
                       camera_index: int, fps: float = 30.0) -> Iterator[Rig]:
    """The lab: the camera device and each robot's brick as the fleet file names it; links that
    are not up within HARDWARE_CONNECT_S stay down (their robots get "no link")."""
    from nxtform.vision.camera import DeviceSettings, DeviceSource

    links = LinkSet(plan.link(r, default_connector(r), time.monotonic_ns)
                    for r in fleet.robots)
    width, height = calib.image_size
    try:
        source = DeviceSource(DeviceSettings(index=camera_index, width=width, height=height,
                                             fps=fps))
    except BaseException:
        links.close_all(0.2)
        raise
    try:
        links.start()
        t_end = time.monotonic() + HARDWARE_CONNECT_S
        while time.monotonic() < t_end and not links.up_mask().all():
            time.sleep(0.05)
        yield Rig(links, source, Tracker(fleet, calib))
    finally:
        links.close_all()
        source.close()
