# Towels and rags (cotton): an open sheet, soft in every direction, with a high friction.
name: cloth
category_id: 17
supercategory: deformable
kind: deformable
shape: cloth
dimensions:
  length_m: [0.2, 0.35]
  width_m: [0.2, 0.3]
mass_kg: 0.08
cloth:
  tension_stiffness: 15
  compression_stiffness: 15
  shear_stiffness: 15
  bending_stiffness: 0.8
  friction: 10
  thickness_m: 0.003
material:
  family: fabric
  palette: [[0.85, 0.85, 0.82], [0.2, 0.35, 0.6], [0.7, 0.15, 0.15], [0.3, 0.55, 0.35], [0.9, 0.8, 0.5]]
  color_jitter: 0.05
  roughness: [0.7, 0.95]
  metallic: [0.0, 0.0]
  pattern: checker
  pattern_palette: [[0.95, 0.95, 0.95], [0.15, 0.15, 0.15]]
  pattern_scale: [4, 10]
