# The floor the camera sees, in metres, world frame: x right, y up (as seen from above), z up.
bounds: {min: [0.0, 0.0], max: [4.0, 3.0]}
# Circular obstacles and rectangular walls (axis-aligned); none in the default arena.
obstacles: []
walls: []
# Markers fixed flat on the floor at surveyed positions (centre), used by `nxtform calibrate floor`.
reference_markers:
  - {marker_id: 40, centre: [0.15, 0.15], size_m: 0.12}
  - {marker_id: 41, centre: [3.85, 0.15], size_m: 0.12}
  - {marker_id: 42, centre: [3.85, 2.85], size_m: 0.12}
  - {marker_id: 43, centre: [0.15, 2.85], size_m: 0.12}
  - {marker_id: 44, centre: [2.0, 0.15], size_m: 0.12}
  - {marker_id: 45, centre: [2.0, 2.85], size_m: 0.12}
