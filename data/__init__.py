"""Tabletop data engine: procedural objects, scenes, SAPIEN renders, SimKinect noise,
NOCS-layout frames and their loaders.

Nothing here imports the other packages of the project (posenet, recon, grasp).
"""

__version__ = "0.1.0"
