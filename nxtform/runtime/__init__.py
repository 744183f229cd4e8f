"""Runtime: the fixed-rate loop, the supervisor, telemetry and run reports."""
