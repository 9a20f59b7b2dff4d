# Apples, oranges and similar round produce.
name: fruit
category_id: 6
supercategory: food
shape: ellipsoid
collision: convex_hull
dimensions:
  radius_x_m: [0.032, 0.042]
  radius_y_m: [0.032, 0.042]
  radius_z_m: [0.028, 0.040]
material:
  family: fruit
  palette: [[0.65, 0.06, 0.05], [0.85, 0.40, 0.04], [0.45, 0.65, 0.10], [0.90, 0.75, 0.15]]
  color_jitter: 0.05
  roughness: [0.3, 0.55]
  metallic: [0.0, 0.0]
