# Grasp stage (thesis 2.2.3, 2.3, 3.2.2, appendix A) -> grasp.config.GraspConfig: the
# defaults as they are. This file holds only what differs from them (nothing, today);
# every field, its units (metres, seconds, radians unless a key says deg) and its reason
# are in grasp/config.py and beside the sampler, planner and robot it belongs to.
#
#   python -m grasp benchmark --method oracle --print_config       # every field with its value
#   python -m grasp benchmark ... --execution.max_candidates 8     # override any of them
#
# thesis_simple.yaml beside it is the thesis's plainer pipeline, for comparison.
