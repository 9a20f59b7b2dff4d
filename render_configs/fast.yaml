# Fast preset: 2 samples, 39.8 dB against a 160-sample reference at 0.08x the CPU time of BlenderProc's
# 64-sample bin recipe per 640x480 view (bench/RESULTS.md).
dataset:
  scenes: 10
  views_per_scene: 4
render:
  samples: 2
  denoiser: openimagedenoise
  denoise_guides: albedo_normal
  denoise_prefilter: fast
