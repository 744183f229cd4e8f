# tools/scenarios.py --count 200 --hard-every 2, scenario 133 (seed 133): a row that becomes
# a column through a passage; the path ends with the column inside it. Its last robot parks
# backwards on a slot inside the passage, with a wall 0.28 m beside it: the wall field bent its
# heading as if it drove forwards, and it stood 8 cm off its slot to the end.
robots: 5
formation: row
corridor_formation: column
duration_s: 60.0
path:
  kind: waypoints
  speed_mps: 0.119
  points:
  - - 1.55
    - 1.718
  - - 3.8
    - 1.718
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
    - 1.989
    - 1.401
    radius_m: 0.057
  walls:
  - min:
    - 2.566
    - 0.0
    max:
    - 2.895
    - 1.442
  - min:
    - 2.566
    - 1.995
    max:
    - 2.895
    - 3.0
  corridors:
  - min:
    - 2.566
    - 1.442
    max:
    - 2.895
    - 1.995
events: []
name: corridor-park
