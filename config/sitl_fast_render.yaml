# The emulator's render settings that trade fidelity for speed (sitl/camera.py, sitl/config.py):
# the ground warped at half the resolution and upsampled, OpenCV's vectorised constant-border warps
# and a saturating uint8 conversion. Merge it over the defaults:
#   deckland sim --scenario default --sitl-config config/sitl_fast_render.yaml
#   deckland campaign --sitl-config config/sitl_fast_render.yaml
# The frames differ from the default ones (a seeded run flies differently); what each gives in speed
# and in the campaign is in benchmarks/lockstep.md and benchmarks/campaign_fast_render/.
render:
  ground_scale: 0.5
  fast_warp: true
