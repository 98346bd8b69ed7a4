# The CI run (tests/python/check_workflow.py): two small simulated subjects and the real
# chessboard captures of ../shared/data twice (calibrated from themselves as reference
# captures, and from their OpenCV calibration file), minutes in all.
rangebody: target/release/rangebody
out: target/workflow/subjects

defaults:
  simulate: {phantom: analytic, stations: 2, positions: 1}
  decode: {}
  triangulate: {}
  fuse: {voxel: 2.0}
  skin: {spacing: 4.0, model: net}
  fit: {template: vhf}
  deform: {pose: bend, joint: ["ankle:10"], steps: 2}

subjects:
  a: {simulate: {seed: 1}}
  b: {simulate: {seed: 2}}
  # a board is no foot: its stages end with the range images
  board:
    reference:
      station0:
        pos0: ../shared/data/procam-chessboard/capture_0
        pos1: ../shared/data/procam-chessboard/capture_1
        pos2: ../shared/data/procam-chessboard/capture_2
    calibrate: {reference: "chessboard:9x7:75"}
    stages: [decode, calibrate, triangulate]
    export:
      range_pos0.ply: range/station0/pos0
      range_pos0.vts: range/station0/pos0
  board-opencv:
    calibration: {station0: ../shared/data/procam-chessboard/calibration_result.xml}
    captures:
      station0:
        pos0: ../shared/data/procam-chessboard/capture_0
    stages: [decode, triangulate]
    export:
      range_pos0.vtp: range/station0/pos0
