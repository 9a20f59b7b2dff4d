# Clear polybags (LDPE film, sealed at both ends) holding a soft item: flat to lightly padded
# (height_m). A stiff-ish film in tension that folds easily; a little pressure keeps it filled.
name: polybag
category_id: 15
supercategory: deformable
kind: deformable
shape: polybag
dimensions:
  length_m: [0.15, 0.28]
  width_m: [0.10, 0.20]
  height_m: [0.005, 0.03]
mass_kg: 0.15  # the bag and its contents
cloth:
  tension_stiffness: 50
  compression_stiffness: 50
  shear_stiffness: 20
  bending_stiffness: 0.2
  friction: 3
  pressure: 4
  thickness_m: 0.0015
material:
  family: film_clear
  palette: [[0.95, 0.96, 0.97], [0.9, 0.93, 0.95], [0.93, 0.95, 0.9]]
  color_jitter: 0.02
  roughness: [0.05, 0.2]
  metallic: [0.0, 0.0]
