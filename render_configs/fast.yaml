# Fast preset: about 2.4 s per 640x480 view on 2 cores at ~36.6 dB PSNR (bench/RESULTS.md).
dataset:
  scenes: 10
  views_per_scene: 4
render:
  samples: 4
  denoiser: openimagedenoise
  denoise_guides: albedo_normal
  denoise_prefilter: fast
