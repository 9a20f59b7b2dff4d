# Flat tins (tuna, shoe polish): short wide cylinders with printed labels.
name: tin
category_id: 10
supercategory: container
shape: cylinder
collision: convex_hull
dimensions:
  radius_m: [0.035, 0.05]
  height_m: [0.025, 0.045]
material:
  family: metal
  palette: [[0.78, 0.78, 0.80], [0.80, 0.65, 0.35]]
  color_jitter: 0.04
  roughness: [0.15, 0.35]
  metallic: [0.7, 1.0]
  pattern: label
  pattern_palette: [[0.15, 0.30, 0.65], [0.80, 0.12, 0.10], [0.95, 0.95, 0.92]]
  pattern_scale: [30, 45]
