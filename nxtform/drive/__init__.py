"""Drive: (v, w) to wheel speed to NXT motor power, and the links to the bricks."""
