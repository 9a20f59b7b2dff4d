# Logistics preset: an e-commerce tote. A VDA KLT 6147 filled to 25% of its volume with printed
# cartons, clear polybags, padded mailers, printed pouches and a few rigid parts. The deformables
# (templates with kind: deformable, settled by Blender's cloth solver) drop in waves of their own
# between the rigid ones, so bags drape over cartons and cartons land on bags; the fill counts a
# bag's rest volume. Small by default (2 scenes x 2 views): cloth waves cost more than rigid ones.
dataset:
  scenes: 2
  views_per_scene: 2
  seed: 0
  min_visible_pixels: 50
camera:
  width: 640
  height: 480
  focal_length_mm: 4.0
  sensor_width_mm: 4.8
  elevation_deg: [60, 90]
  distance_m: [0.85, 1.1]
  exposure: auto
bin:
  klt: "6147"
  color: [0.12, 0.12, 0.13]  # a dark grey tote
objects:
  fill: 0.25
  classes: {carton: 4, box: 3, can: 2, bottle: 1, polybag: 2, mailer: 1, pouch: 2}
render:
  samples: 6
  denoise_prefilter: fast
  denoiser: openimagedenoise
  denoise_guides: albedo_normal
  light_tree: false
grasps:
  enabled: true  # suction on film is the hard case of a logistics pick
