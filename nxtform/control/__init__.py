"""Control: reference paths, the vector field, tracking laws, formations and avoidance."""
