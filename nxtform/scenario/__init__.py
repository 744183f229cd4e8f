"""What is flown, resolved once: fleet, arena, path, formations, events, seed, start poses."""
