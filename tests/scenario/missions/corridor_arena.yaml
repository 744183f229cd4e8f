# The arena of corridor_post.yaml (a 0.6 m passage through a wall, a post before its mouth), for
# tools/bench_control.py's look-ahead figures.
bounds: {min: [0.0, 0.0], max: [4.0, 3.0]}
obstacles:
  - {centre: [2.15, 1.74], radius_m: 0.08}
walls:
  - {min: [2.4, 0.0], max: [2.8, 1.2]}
  - {min: [2.4, 1.8], max: [2.8, 3.0]}
corridors:
  - {min: [2.4, 1.2], max: [2.8, 1.8]}
