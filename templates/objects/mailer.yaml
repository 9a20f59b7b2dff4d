# Padded paper mailers (a bubble lining inside kraft or white paper): a thick, stiffer bag.
name: mailer
category_id: 18
supercategory: deformable
kind: deformable
shape: polybag
dimensions:
  length_m: [0.18, 0.28]
  width_m: [0.13, 0.20]
  height_m: [0.015, 0.04]
mass_kg: 0.2  # the mailer and its contents
cloth:
  tension_stiffness: 80
  compression_stiffness: 80
  shear_stiffness: 40
  bending_stiffness: 5
  friction: 6
  pressure: 2
  thickness_m: 0.002
material:
  family: paper
  palette: [[0.62, 0.45, 0.28], [0.85, 0.84, 0.8], [0.55, 0.4, 0.25]]
  color_jitter: 0.04
  roughness: [0.6, 0.85]
  metallic: [0.0, 0.0]
  pattern: mottled
  pattern_scale: [15, 30]
