"""nxtform's side of the simulated world: its control socket, its clock held, its events.

The product reaches the world only as it would reach hardware (bricks through nxt-python on
the world's ptys, the camera through its frame ring) and through the one control socket whose
client lives here. Nothing here imports hw_mock: the two sides share only the file formats of
`nxtform.scenario.wire`.
"""
