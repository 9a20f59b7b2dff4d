# Printed film pouches: stand-up pouches with a gusseted floor (coffee, snacks) and, for a gusset
# under 15 mm, flat sachets sealed top and bottom. Laminated film: stiffer than a polybag.
name: pouch
category_id: 16
supercategory: deformable
kind: deformable
shape: pouch
dimensions:
  width_m: [0.10, 0.17]
  height_m: [0.12, 0.21]
  gusset_m: [0.006, 0.05]
mass_kg: 0.06  # the pouch and its contents
cloth:
  tension_stiffness: 60
  compression_stiffness: 60
  shear_stiffness: 30
  bending_stiffness: 2
  friction: 4
  pressure: 3
  thickness_m: 0.0015
material:
  family: film_printed
  palette: [[0.75, 0.1, 0.1], [0.1, 0.1, 0.1], [0.9, 0.75, 0.15], [0.15, 0.4, 0.2], [0.85, 0.85, 0.85]]
  color_jitter: 0.04
  roughness: [0.1, 0.3]
  metallic: [0.0, 0.3]
  pattern: label
  pattern_palette: [[0.95, 0.95, 0.92], [0.1, 0.1, 0.1]]
  pattern_scale: [20, 35]
