# A wedge meets a passage too narrow for it: the supervisor switches to a column before the
# mouth and back to the wedge once the last robot is out.
name: corridor
robots: 4
formation: wedge
corridor_formation: column
duration_s: 40
path: {kind: waypoints, speed_mps: 0.12, points: [[0.2, 1.5], [3.8, 1.5]]}
arena:
  bounds: {min: [0.0, 0.0], max: [4.0, 3.0]}
  walls:
    - {min: [1.6, 0.0], max: [2.0, 1.2]}
    - {min: [1.6, 1.8], max: [2.0, 3.0]}
  corridors:
    - {min: [1.6, 1.2], max: [2.0, 1.8]}
