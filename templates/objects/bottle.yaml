# Plastic bottles (opaque HDPE / tinted PET look).
name: bottle
category_id: 3
supercategory: container
shape: bottle
collision: convex_hull
dimensions:
  radius_m: [0.024, 0.04]
  height_m: [0.13, 0.22]
  neck_radius_m: [0.009, 0.014]
material:
  family: plastic
  palette: [[0.90, 0.90, 0.88], [0.15, 0.45, 0.20], [0.10, 0.30, 0.65], [0.85, 0.65, 0.10]]
  color_jitter: 0.05
  roughness: [0.15, 0.35]
  metallic: [0.0, 0.0]
