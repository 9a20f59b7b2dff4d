# Quick default: a small demo dataset in a few minutes on 2 CPU cores. Each bin is filled to 30% of
# its volume (about 30 objects, in waves), so objects lie on one another: occlusion and layers worth
# labelling.
# Every key is optional; `python -m generator config-docs` lists all of them with defaults.
dataset:
  scenes: 3
  views_per_scene: 3
  seed: 0
  min_visible_pixels: 50
camera:
  width: 640
  height: 480
  focal_length_mm: 4.0
  sensor_width_mm: 4.8
  elevation_deg: [55, 90]
  distance_m: [0.85, 1.15]
  exposure: auto  # metered per view on the bin interior, like an industrial camera (docs/appearance.md, "Exposure")
bin:
  klt: "6147"  # a VDA KLT 6147 (600 x 400 x 147 mm) with rim, ribs and handle openings
  color: [0.16, 0.22, 0.32]  # blue-grey polypropylene (linear RGB)
objects:
  fill: 0.3
  classes: {box: 1, can: 1, bottle: 1, mug: 1, bowl: 1, fruit: 1}
render:
  samples: 6  # 42.4 dB against a 160-sample reference; 10 samples buy 1.4 dB more for 1.6x the time (bench/RESULTS.md)
  denoise_prefilter: fast
  denoiser: openimagedenoise
  denoise_guides: albedo_normal
  light_tree: false
