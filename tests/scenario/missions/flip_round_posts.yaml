# tools/scenarios.py plain mission 133 (seed 133): a row of four on the circle past three
# posts, r4 lost at 19.5 s. At 23.8 s the breaker flips r3's side round the posts (held 90
# ticks by the safety filter without progress), and the supervisor has it rejoin its route.
# tests/scenario/test_stage_events.py flies it with --seed 133 (25 s of it).
name: flip-round-posts
robots: 4
formation: row
duration_s: 60.0
path: circle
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
    - 2.239
    - 2.345
    radius_m: 0.058
  - centre:
    - 1.676
    - 2.021
    radius_m: 0.066
  - centre:
    - 2.502
    - 2.461
    radius_m: 0.073
events:
- at_s: 19.5
  lose: r4
- at_s: 28.0
  switch: diamond
- at_s: 28.2
  switch: wedge
- at_s: 28.6
  restore: r4
