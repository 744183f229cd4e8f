# tools/scenarios.py --count 200 --hard-every 2, scenario 87 (seed 87): a wedge through a
# passage in a wall; two robots lost before it and brought back once the team is through.
# Before the routes round walls, r3 came back on the wrong side and stood at the wall face
# 1 m from its slot until the end.
robots: 4
formation: wedge
corridor_formation: column
duration_s: 60.0
path:
  kind: waypoints
  speed_mps: 0.084
  points:
  - - 1.25
    - 1.369
  - - 3.8
    - 1.369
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
    - 2.005
    - 1.687
    radius_m: 0.078
  walls:
  - min:
    - 2.353
    - 0.0
    max:
    - 2.607
    - 1.05
  - min:
    - 2.353
    - 1.687
    max:
    - 2.607
    - 3.0
  corridors:
  - min:
    - 2.353
    - 1.05
    max:
    - 2.607
    - 1.687
events:
- at_s: 12.1
  lose: r3
- at_s: 12.1
  lose: r2
- at_s: 21.2
  restore: r2
- at_s: 25.4
  restore: r3
name: corridor-double-loss
