# A wedge on the circle through a field of posts: each robot bends around the posts near it
# (modified vector field) and rejoins its slot; one more post appears at 30 s.
name: obstacles
robots: 4
formation: wedge
duration_s: 60
path: circle
arena:
  bounds: {min: [0.0, 0.0], max: [4.0, 3.0]}
  obstacles:
    - {centre: [2.0, 2.45], radius_m: 0.08}
    - {centre: [1.15, 1.1], radius_m: 0.08}
    - {centre: [2.95, 1.2], radius_m: 0.08}
events:
  - {at_s: 30, add_obstacle: {centre: [2.6, 0.75], radius_m: 0.08}}
