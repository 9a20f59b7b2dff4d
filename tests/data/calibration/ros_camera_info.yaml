# A ROS camera_info calibration as written by camera_calibration (cameracalibrator.py),
# rectified colour stream: no distortion left.
image_width: 640
image_height: 480
camera_name: bin_camera
camera_matrix:
  rows: 3
  cols: 3
  data: [615.3, 0, 322.1, 0, 615.7, 238.9, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0, 0, 0, 0, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [615.3, 0, 322.1, 0, 0, 615.7, 238.9, 0, 0, 0, 1, 0]
