"""Pose metrics: functional core and torchmetrics wrappers."""
