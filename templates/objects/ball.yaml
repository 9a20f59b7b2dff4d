# Balls (toys, sports): near-spheres with a mottled finish.
name: ball
category_id: 11
supercategory: toy
shape: ellipsoid
collision: convex_hull
dimensions:
  radius_x_m: [0.025, 0.04]
  radius_y_m: [0.025, 0.04]
  radius_z_m: [0.025, 0.04]
material:
  family: rubber
  palette: [[0.85, 0.85, 0.20], [0.15, 0.40, 0.80], [0.85, 0.20, 0.15], [0.95, 0.95, 0.95]]
  color_jitter: 0.05
  roughness: [0.4, 0.7]
  metallic: [0.0, 0.0]
  pattern: mottled
  pattern_scale: [20, 35]
