# A study: the subjects, and each stage's settings (defaults, then per subject).
# Settings are the stage's command-line options: `voxel: 1` → --voxel 1, a list repeats the
# option, `param: {k: v}` → --param k=v (docs/cli.md lists them).
rangebody: rangebody          # the program: on PATH, or a path (target/release/rangebody)
out: subjects                 # OUT/<subject>/archive.h5 and OUT/<subject>/done/<stage>.json

defaults:
  simulate: {phantom: vhf, stations: 4, positions: 2, noise: 1.0}
  decode: {}
  triangulate: {}
  fuse: {voxel: 1.0}
  skin: {spacing: 2.0, model: cloth}
  fit: {template: vhf}
  deform: {pose: bend, joint: ["ankle:20", "mtp:20"], steps: 20}

subjects:
  vhf-seed1: {simulate: {seed: 1}}
  vhf-seed2: {simulate: {seed: 2}}
  vhf-small:
    simulate: {seed: 3, subject_scale: 0.9}
    fuse: {voxel: 1.5}
