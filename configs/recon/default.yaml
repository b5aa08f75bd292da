# Scene reconstruction (recon.reconstruct.ReconConfig). Units: metres, degrees.
# The command line (python -m recon ...) overrides detector, views, depth, model_set,
# refine, method, matching.distance and the oracle's pose noise.
method: ffb6d            # ffb6d: 9-DoF detections + CAD matching; planes: the plane-based baseline
detector: oracle         # oracle (frame ground truth) | predictor (posenet checkpoint)
model_set: open          # open: train-split models only; closed: every model
views: top-down          # top-down | all | [view ids]
depth: noisy             # clean | noisy (SimKinect)
refine: true
min_score: 0.0
max_detections: 32     # per view, highest scores first (a poorly trained network can report dozens)
table: {size: [1.2, 1.0], thickness: 0.05}
matching:
  distance: visible      # one-way | two-way | visible (benchmarks/results/recon.md compares them)
  model_points: 2048
  observed_points: 512
  shortlist: 16
  coarse_model_points: 512
  coarse_observed_points: 256
  truncation_m: 0.02
  point_to_plane: true
  chunk_models: 2
  threads: 1
support:
  distance_threshold_m: 0.004
  iterations: 1000
  max_tilt_deg: 10.0
refinement:
  clearance_m: 0.005     # twin objects kept 5 mm apart, as the scene sampler keeps them
  max_iterations: 30
  max_translation_m: 0.04
  shrink_step: 0.02
  min_scale: 0.85
oracle:
  noise: {rot_deg: 5.0, trans_m: 0.01, scale_frac: 0.05}
  erode_px: 1
  seed: 0
fusion:
  centre_radius_m: 0.04
  rotation_outlier_deg: 30.0
