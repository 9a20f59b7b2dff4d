# Clear PET bottles: transparent, so depth sensors and detectors see the bin through them.
name: clear_bottle
category_id: 13
supercategory: container
shape: bottle
collision: convex_hull
dimensions:
  radius_m: [0.028, 0.04]
  height_m: [0.15, 0.23]
  neck_radius_m: [0.01, 0.014]
material:
  family: clear_plastic
  palette: [[0.95, 0.97, 0.97], [0.85, 0.95, 0.9], [0.8, 0.88, 0.95]]
  color_jitter: 0.02
  roughness: [0.02, 0.08]
  metallic: [0.0, 0.0]
