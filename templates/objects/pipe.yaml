# Short pipe sections (plastic or steel): hollow, so they collide as convex ring pieces.
name: pipe
category_id: 7
supercategory: industrial
shape: tube
collision: convex_parts
dimensions:
  radius_m: [0.015, 0.03]
  height_m: [0.05, 0.12]
  wall_m: [0.002, 0.005]
material:
  family: plastic
  palette: [[0.85, 0.85, 0.82], [0.20, 0.45, 0.75], [0.55, 0.56, 0.58]]
  color_jitter: 0.04
  roughness: [0.25, 0.5]
  metallic: [0.0, 0.6]
