# Angle brackets (sheet metal): an L profile, colliding as its two legs.
name: bracket
category_id: 8
supercategory: industrial
shape: bracket
collision: convex_parts
dimensions:
  length_m: [0.04, 0.08]
  width_m: [0.02, 0.04]
  height_m: [0.03, 0.07]
  thickness_m: [0.003, 0.006]
material:
  family: brushed_metal
  palette: [[0.62, 0.63, 0.66], [0.25, 0.26, 0.28], [0.75, 0.62, 0.25]]
  color_jitter: 0.03
  roughness: [0.25, 0.45]
  metallic: [0.8, 1.0]
