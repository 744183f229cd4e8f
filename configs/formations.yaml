# Formations by name. Slots are offsets in the virtual target's frame: along (forward, m) and
# lateral (to the left, m). Generated kinds take `spacing_m`; `custom` takes an explicit list of
# slots (at least as many as robots). `nxtform fly --formation NAME` picks one.
formations:
  column:       {kind: column, spacing_m: 0.3}
  row:          {kind: row, spacing_m: 0.3}
  line_abreast: {kind: row, spacing_m: 0.4}
  wedge:        {kind: wedge, spacing_m: 0.3}
  diamond:      {kind: diamond, spacing_m: 0.3}
  echelon:      {kind: echelon, spacing_m: 0.3, side: right}
  echelon_left: {kind: echelon, spacing_m: 0.3, side: left}
  box:
    kind: custom
    slots: [[0.0, 0.2], [0.0, -0.2], [-0.4, 0.2], [-0.4, -0.2], [-0.8, 0.2], [-0.8, -0.2]]
