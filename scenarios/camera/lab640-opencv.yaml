%YAML:1.0
---
calibration_time: "2026-12-15"
image_width: 640
image_height: 480
camera_matrix: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 4.2e+02, 0., 3.192e+02, 0., 4.215e+02, 2.413e+02, 0., 0., 1. ]
distortion_coefficients: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -1.2e-01, 3.0e-02, 5.0e-04, -4.0e-04, 0. ]
