"""hw_mock: the physical world when there is no hardware (robots, NXT bricks, overhead camera)."""
