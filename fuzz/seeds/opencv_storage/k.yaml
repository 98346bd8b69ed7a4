%YAML:1.0
---
cam_int: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1000., 0., 320., 0., 1000., 240., 0., 0., 1. ]
img_shape: [ 480, 640 ]
rms: 0.25
