"""Reconstruction baselines."""
