# The CI run (tests/python/check_workflow.py): three small simulated subjects, minutes in all.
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
  c: {simulate: {seed: 3}}
