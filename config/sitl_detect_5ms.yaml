# A faster companion than the paper's Odroid XU4: the detection's compute 5 ms instead of the
# default 12 ms (Table I), so that a detection reaches the companion 10 + 5 = 15 ms after its
# capture instead of 25 ms. Merge it over the defaults:
#   deckland sim --scenario default --sitl-config config/sitl_detect_5ms.yaml
#   deckland campaign --sitl-config config/sitl_detect_5ms.yaml
# What it does to the lockstep's speed: benchmarks/lockstep.md.
render:
  detect_time_s: 0.005
