# Scene reconstruction (recon.reconstruct.ReconConfig): recon's defaults, which this file
# leaves as they are; it holds only what differs from them (nothing, today).
#
#   python -m recon --print_config                   # every field with its value
#   python -m recon ... --refinement.clearance_m 0.004 --cover.enabled false   # override any of them
#
# The defaults worth knowing (units: metres, degrees): detections from the frames' ground
# truth (detector: oracle) unless --checkpoint names a network; matching against train-split
# models only (model_set: open) on the top-down view's SimKinect depth; physical refinement
# keeping objects 8 mm apart (refinement.clearance_m); recovery of missed objects and
# duplicate removal (recovery.*) and the cover of the observation (cover.*) on; the fit to
# the observation (fit.*) off. See benchmarks/BENCHMARKS.md for what each buys.
