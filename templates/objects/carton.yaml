# Printed retail cartons (cereal, tea): boxes with a printed-label look.
name: carton
category_id: 12
supercategory: packaging
shape: box
collision: convex_hull
dimensions:
  length_m: [0.08, 0.15]
  width_m: [0.03, 0.06]
  height_m: [0.10, 0.18]
material:
  family: cardboard
  palette: [[0.80, 0.12, 0.10], [0.95, 0.80, 0.20], [0.15, 0.45, 0.25], [0.20, 0.30, 0.65]]
  color_jitter: 0.04
  roughness: [0.35, 0.55]
  metallic: [0.0, 0.0]
  pattern: label
  pattern_palette: [[0.95, 0.95, 0.92], [0.10, 0.10, 0.10]]
  pattern_scale: [20, 35]
