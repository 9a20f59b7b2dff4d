# Rubber seals and rings: a torus, colliding as convex sectors.
name: ring
category_id: 9
supercategory: industrial
shape: torus
collision: convex_parts
dimensions:
  major_radius_m: [0.02, 0.04]
  minor_radius_m: [0.005, 0.01]
material:
  family: rubber
  palette: [[0.08, 0.08, 0.08], [0.55, 0.12, 0.10], [0.15, 0.30, 0.60]]
  color_jitter: 0.03
  roughness: [0.5, 0.8]
  metallic: [0.0, 0.0]
