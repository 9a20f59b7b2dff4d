# Glass jars (soda-lime glass, clear or lightly tinted).
name: glass_jar
category_id: 14
supercategory: container
shape: cylinder
collision: convex_hull
dimensions:
  radius_m: [0.03, 0.045]
  height_m: [0.08, 0.14]
material:
  family: glass
  palette: [[0.97, 0.98, 0.98], [0.85, 0.9, 0.8], [0.9, 0.8, 0.65]]
  color_jitter: 0.01
  roughness: [0.0, 0.03]
  metallic: [0.0, 0.0]
