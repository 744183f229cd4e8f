# tools/scenarios.py plain mission 96 (seed 96): a row of four on the figure-eight; r1 passed
# the first post on its east side, into the 0.185 m gap between it and the arena's edge, where
# it was cornered at 17.9 s and the breaker flipped its side at 19.6 s. Now the field passes a
# post against a wall on its open side. tests/scenario/test_stage_events.py flies it with
# --seed 96.
name: post-by-the-edge
robots: 4
formation: row
duration_s: 60.0
path: figure8
arena:
  bounds:
    min:
    - 0.0
    - 0.0
    max:
    - 4.0
    - 3.0
  obstacles:
  - centre:
    - 3.754
    - 1.365
    radius_m: 0.061
  - centre:
    - 0.969
    - 1.547
    radius_m: 0.066
  - centre:
    - 1.591
    - 2.352
    radius_m: 0.062
events:
- at_s: 22.9
  switch: column
