# Industrial preset: bins of one part number, poured in by the dozen. One procedural part (angle
# brackets) fills 45% of a 400 x 300 mm small load carrier's volume (counted as convex hulls, about
# 130 parts), dropped in automatic waves and settled before rendering. Other shipped parts:
# pipe, ring, box. Your own part (OBJ, PLY, STL, glTF), named after its file:
#   objects:
#     fill: 0.45
#     mesh_paths: [parts/flange.stl]   # a sidecar parts/flange.yaml may set units, mass_kg, friction, ...
#     classes: {flange: 1}
dataset:
  scenes: 10
  views_per_scene: 3
camera:
  width: 640
  height: 480
  elevation_deg: [60, 90]
  distance_m: [0.7, 0.9]
bin:
  outer_length_m: 0.4
  outer_width_m: 0.3
  height_m: 0.147
  corner_radius_m: 0.02
  color: [0.08, 0.18, 0.45]
objects:
  fill: 0.45
  classes: {bracket: 1}
render:
  samples: 10
  denoise_prefilter: fast
  denoiser: openimagedenoise
  denoise_guides: albedo_normal
  light_tree: false
