# r3's brick dies at 20 s (motors off, marker covered): the other three re-form the wedge with
# one slot fewer; r3 comes back at 40 s and is taken in again.
name: loss_recovery
robots: 4
formation: wedge
duration_s: 60
path: circle
events:
  - {at_s: 20, lose: r3}
  - {at_s: 40, restore: r3}
