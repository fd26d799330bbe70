# ROS camera_info of the paper arena's (simulated) overhead camera.
image_width: 1280
image_height: 960
camera_name: overhead
camera_matrix:
  rows: 3
  cols: 3
  data: [540.0, 0.0, 641.3, 0.0, 540.0, 478.6, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.16, 0.035, 0.0004, -0.0003, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [540.0, 0.0, 641.3, 0.0, 0.0, 540.0, 478.6, 0.0, 0.0, 0.0, 1.0, 0.0]
