"""Vision: frame sources, ArUco detection, pose tracking and camera calibration."""
