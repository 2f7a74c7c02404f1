# The emulator's render setting that trades the most fidelity for speed (sitl/camera.py,
# sitl/config.py): the ground warped at half the resolution and upsampled (the platform, pad and
# tag stay at full resolution). Merge it over the defaults:
#   deckland sim --scenario default --sitl-config config/sitl_fast_render.yaml
#   deckland campaign --sitl-config config/sitl_fast_render.yaml
# The frames differ from the default ones (a seeded run flies differently); what it gives in speed
# is in benchmarks/lockstep.md.
render:
  ground_scale: 0.5
