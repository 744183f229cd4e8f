# The robots of the lab. One entry per robot; key names are read by the driver, the tracker and
# the tools, keep them. Units: metres. Ports A, B, C. motor_direction -1 for motors mounted so
# that positive power drives the robot backwards. marker_yaw_deg (optional, default 0): how far
# the marker is mounted turned from the robot's heading, counter-clockwise, in degrees
# (`nxtform calibrate motors --check --write-fix` measures and writes it).
#
# brick: a Bluetooth address (nxt-python's bluetooth backend), a device file such as
# /dev/rfcomm0 (devfile backend), "usb" / "usb:<brick name>", or "mock:<name>" for hw_mock.
robots:
  - {name: r1, marker_id: 1, marker_size_m: 0.08, marker_height_m: 0.12, brick: "mock:r1",
     left_port: B, right_port: C, motor_direction: 1, wheel_radius_m: 0.028, track_m: 0.12,
     radius_m: 0.09}
  - {name: r2, marker_id: 2, marker_size_m: 0.08, marker_height_m: 0.12, brick: "mock:r2",
     left_port: B, right_port: C, motor_direction: 1, wheel_radius_m: 0.028, track_m: 0.12,
     radius_m: 0.09}
  - {name: r3, marker_id: 3, marker_size_m: 0.08, marker_height_m: 0.12, brick: "mock:r3",
     left_port: B, right_port: C, motor_direction: 1, wheel_radius_m: 0.028, track_m: 0.12,
     radius_m: 0.09}
  - {name: r4, marker_id: 4, marker_size_m: 0.08, marker_height_m: 0.12, brick: "mock:r4",
     left_port: B, right_port: C, motor_direction: 1, wheel_radius_m: 0.028, track_m: 0.12,
     radius_m: 0.09}
  - {name: r5, marker_id: 5, marker_size_m: 0.08, marker_height_m: 0.12, brick: "mock:r5",
     left_port: B, right_port: C, motor_direction: 1, wheel_radius_m: 0.028, track_m: 0.12,
     radius_m: 0.09}
  - {name: r6, marker_id: 6, marker_size_m: 0.08, marker_height_m: 0.12, brick: "mock:r6",
     left_port: B, right_port: C, motor_direction: 1, wheel_radius_m: 0.028, track_m: 0.12,
     radius_m: 0.09}
