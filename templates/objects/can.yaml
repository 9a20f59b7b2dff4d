# Food and drink cans: brushed metal.
name: can
category_id: 2
supercategory: container
shape: cylinder
collision: convex_hull
dimensions:
  radius_m: [0.026, 0.042]
  height_m: [0.07, 0.125]
material:
  family: brushed_metal
  palette: [[0.80, 0.80, 0.82], [0.85, 0.70, 0.45], [0.75, 0.20, 0.18]]
  color_jitter: 0.04
  roughness: [0.18, 0.40]
  metallic: [0.85, 1.0]
