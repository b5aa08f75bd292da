"""Scene reconstruction: RGB-D detections -> a physically valid ``SceneSpec`` twin.

Pipeline (:func:`recon.reconstruct.reconstruct_scene`): detections (a pose network's, or
the oracle's from the frame labels) -> table plane (RANSAC) -> optional multi-view fusion
-> CAD matching with 3-DoF rescaling (or the plane-based baseline) -> objects set down on
the table -> physical refinement (upright, resting, penetration-free, checked in SAPIEN).

Modules: ``matching`` (model scoring), ``support`` (table plane), ``collision`` (exact hull
penetration), ``refine``, ``metrics`` (Chamfer distances, stability), ``oracle``,
``fusion``, ``reconstruct`` (pipeline and config), ``visualize``, ``baselines.planes``.
Command line: ``python -m recon --help``.
"""

from recon.reconstruct import ReconConfig, ReconResult, reconstruct_scene

__all__ = ["ReconConfig", "ReconResult", "reconstruct_scene"]
