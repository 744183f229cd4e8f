# Four robots, r3's brick lost at 5 s and back at 10 s (tests/agents/test_held_agents.py): on
# held time through two brick agents, the same flight as on the controller's own links.
name: held_loss
robots: 4
formation: wedge
duration_s: 16
path: circle
events:
  - {at_s: 5, lose: r3}
  - {at_s: 10, restore: r3}
