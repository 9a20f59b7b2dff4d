# Ceramic mugs with a handle (concave: collides as convex pieces).
name: mug
category_id: 4
supercategory: kitchenware
shape: mug
collision: convex_parts
dimensions:
  radius_m: [0.035, 0.045]
  height_m: [0.08, 0.105]
  wall_m: [0.004, 0.006]
material:
  family: plastic
  palette: [[0.92, 0.92, 0.90], [0.20, 0.30, 0.55], [0.70, 0.15, 0.12], [0.20, 0.20, 0.20]]
  color_jitter: 0.04
  roughness: [0.08, 0.25]
  metallic: [0.0, 0.0]
