# Cardboard and printed retail boxes.
name: box
category_id: 1
supercategory: packaging
shape: box
collision: convex_hull
dimensions:
  length_m: [0.06, 0.16]
  width_m: [0.04, 0.10]
  height_m: [0.025, 0.07]
material:
  family: cardboard
  palette: [[0.48, 0.33, 0.18], [0.60, 0.45, 0.28], [0.80, 0.78, 0.72], [0.10, 0.25, 0.55], [0.70, 0.12, 0.10]]
  color_jitter: 0.06
  roughness: [0.55, 0.85]
  metallic: [0.0, 0.0]
