%YAML:1.0
---
calibration_time: "Mon 14 Dec 2026 10:12:03 UTC"
nr_of_frames: 25
image_width: 320
image_height: 240
board_width: 9
board_height: 6
square_size: 2.5000000372529030e-02
flags: 0
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 2.6241e+02, 0., 1.5873e+02, 0., 2.6987e+02,
       1.2131e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 5
   cols: 1
   dt: d
   data: [ 0., 0., 0., 0., 0. ]
avg_reprojection_error: 2.1350000000000000e-01
