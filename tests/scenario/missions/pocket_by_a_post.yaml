# tools/scenarios.py plain mission 27 (seed 27): a row of four on the figure-eight. r1 is lost
# at 24.6 s 0.21 m from the post at (2.953, 0.807), surface to surface, and r2 stands in the
# pocket between them. Until session 16 it was cornered at 27.3 s and drove out along its
# way out, and the breaker flipped its side at 29.2 s; driving the field's share at the speed
# once aligned after a second held (AvoidanceStage's `aligned_after`), it leaves by the
# field's turn and neither is needed.
# tests/scenario/test_stage_events.py flies it with --seed 27.
name: pocket-by-a-post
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
    - 2.953
    - 0.807
    radius_m: 0.089
  - centre:
    - 1.084
    - 1.353
    radius_m: 0.055
events:
- at_s: 15.2
  switch: row
- at_s: 24.6
  lose: r1
- at_s: 33.5
  switch: diamond
- at_s: 38.2
  restore: r1
