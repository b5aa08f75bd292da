"""Grasping baselines."""
