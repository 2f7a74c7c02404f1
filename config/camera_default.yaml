# The default downward camera (CONTRACTS.md) in ROS camera_info form: mvBlueFOX-MLC200w, 752x480.
image_width: 752
image_height: 480
camera_name: downward
camera_matrix:
  rows: 3
  cols: 3
  data: [420.0, 0.0, 375.5, 0.0, 420.0, 239.5, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.0, 0.0, 0.0, 0.0, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [420.0, 0.0, 375.5, 0.0, 0.0, 420.0, 239.5, 0.0, 0.0, 0.0, 1.0, 0.0]
