# Plastic and ceramic bowls (concave: collides as convex pieces).
name: bowl
category_id: 5
supercategory: kitchenware
shape: bowl
collision: convex_parts
dimensions:
  radius_m: [0.06, 0.085]
  height_m: [0.04, 0.065]
  wall_m: [0.004, 0.007]
material:
  family: plastic
  palette: [[0.92, 0.90, 0.85], [0.55, 0.75, 0.85], [0.85, 0.55, 0.20], [0.25, 0.55, 0.30]]
  color_jitter: 0.05
  roughness: [0.12, 0.4]
  metallic: [0.0, 0.0]
