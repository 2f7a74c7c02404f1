# The detection's compute time of the paper's detector on its Odroid XU4 (12 ms per 752x480 image,
# its Table I) instead of the default 5 ms: in lockstep a detection then reaches the companion
# 10 + 12 = 22 ms after its capture (25 ms: the next physics step). Merge it over the defaults:
#   deckland sim --scenario default --sitl-config config/sitl_paper_detect_time.yaml
#   deckland campaign --sitl-config config/sitl_paper_detect_time.yaml
# What it does to the campaign and to the lockstep's speed: benchmarks/campaign_paper_detect_time/
# and benchmarks/lockstep.md.
render:
  detect_time_s: 0.012
