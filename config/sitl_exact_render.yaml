# The exact render (sitl/camera.py): OpenCV's fixed-point warps with a mirrored border and a
# clip-and-cast to uint8, instead of the default's vectorised constant-border warps and saturating
# conversion (every pixel within two gray levels of these but along the pad's edge). Merge it over
# the defaults:
#   deckland sim --scenario default --sitl-config config/sitl_exact_render.yaml
#   deckland campaign --sitl-config config/sitl_exact_render.yaml
# What it costs in speed: benchmarks/lockstep.md.
render:
  fast_warp: false
