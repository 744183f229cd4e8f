# The robots of the recorded test clips (tools/make_recordings.py).
robots:
- name: r1
  marker_id: 1
  marker_size_m: 0.08
  marker_height_m: 0.12
  brick: mock:r1
  left_port: B
  right_port: C
  motor_direction: 1
  wheel_radius_m: 0.028
  track_m: 0.12
  radius_m: 0.09
- name: r2
  marker_id: 2
  marker_size_m: 0.08
  marker_height_m: 0.12
  brick: mock:r2
  left_port: B
  right_port: C
  motor_direction: 1
  wheel_radius_m: 0.028
  track_m: 0.12
  radius_m: 0.09
- name: r3
  marker_id: 3
  marker_size_m: 0.08
  marker_height_m: 0.12
  brick: mock:r3
  left_port: B
  right_port: C
  motor_direction: 1
  wheel_radius_m: 0.028
  track_m: 0.12
  radius_m: 0.09
- name: r4
  marker_id: 4
  marker_size_m: 0.08
  marker_height_m: 0.12
  brick: mock:r4
  left_port: B
  right_port: C
  motor_direction: 1
  wheel_radius_m: 0.028
  track_m: 0.12
  radius_m: 0.09
