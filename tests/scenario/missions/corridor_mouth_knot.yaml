# tools/scenarios.py --hard-every 2 mission 61 (seed 61): a row of seven meets a corridor
# with two posts at its mouth, and two robots are lost at once at 14.9 s. At 19.8 s r5 is
# cornered against the posts and drives out along its way out, r7 backing off out of it,
# among the supervisor's re-joins and re-plans.
# tests/scenario/test_stage_events.py flies it with --seed 61 (22 s of it).
robots: 7
formation: row
corridor_formation: column
duration_s: 22.0
path:
  kind: waypoints
  speed_mps: 0.1
  points:
  - - 2.15
    - 1.833
  - - 3.8
    - 1.833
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
    - 2.504
    - 2.178
    radius_m: 0.074
  - centre:
    - 2.542
    - 2.251
    radius_m: 0.057
  walls:
  - min:
    - 2.888
    - 0.0
    max:
    - 3.179
    - 1.492
  - min:
    - 2.888
    - 2.175
    max:
    - 3.179
    - 3.0
  corridors:
  - min:
    - 2.888
    - 1.492
    max:
    - 3.179
    - 2.175
events:
- at_s: 14.9
  lose: r6
- at_s: 14.9
  lose: r3
- at_s: 24.0
  restore: r6
- at_s: 26.4
  restore: r3
name: hard-61-corridor
