# Five robots in a row meet a walled passage 0.6 m wide with a post just before its mouth,
# then turn north: the look-ahead must take the team through as a column and, once the last
# robot is out of the passage, back to the row (at the spacing the arena's edge leaves).
name: corridor_post
robots: 5
formation: row
formations: [row, column]
duration_s: 60
path: {kind: waypoints, speed_mps: 0.12, points: [[0.4, 1.5], [3.35, 1.5], [3.35, 2.6]]}
arena:
  bounds: {min: [0.0, 0.0], max: [4.0, 3.0]}
  obstacles:
    - {centre: [2.15, 1.74], radius_m: 0.08}
  walls:
    - {min: [2.4, 0.0], max: [2.8, 1.2]}
    - {min: [2.4, 1.8], max: [2.8, 3.0]}
  corridors:
    - {min: [2.4, 1.2], max: [2.8, 1.8]}
