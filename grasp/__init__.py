"""grasp package."""
